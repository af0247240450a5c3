"""Frozen-encoder features for behaviour cloning: the embedding cache, history fusion, proprio.

Every demo frame is encoded once per (encoder, dataset, camera, preprocessing) and the (N, D)
[CLS] embeddings are cached on disk as safetensors (+ a JSON sidecar), keyed by a hash of the
encoder's weights and config, the dataset's meta/info.json and episode count, the camera, the
image size and the encoder's inference precision (bf16 / fp16 when not fp32, stp.precision), so a changed encoder or setting never reuses a stale cache.

(The dataset part also hashes meta/stats.json and the episode metadata, so a re-collection with
other seeds but the same shape is a new key.)

The policy input is built by ONE function, `policy_inputs`, for training (windows gathered from the
cached demo embeddings by `history_indices`) and for rollouts (a running `History`), so the two
cannot disagree. Fusion is CortexBench's "flare": for a window e_{t-k+1..t},
`[e_{t-k+2}-e_{t-k+1}, ..., e_t-e_{t-1}, e_t]` (k=3: `[e_{t-1}-e_{t-2}, e_t-e_{t-1}, e_t]`;
k=1: `e_t`), indices clamped at the episode start (the first frame repeated). Camera views are
concatenated in the protocol's camera order, then proprio is appended.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from stp.data.lerobot import decode_episode_frames, is_dataset, open_dataset
from stp.errors import DataError
from stp.io import atomic_write, cache_root, write_text_atomic

CACHE_VERSION = 1


# --------------------------------------------------------------------------------------------
# History fusion (shared by training and rollouts)
# --------------------------------------------------------------------------------------------
def fuse_history(window: torch.Tensor) -> torch.Tensor:
    """Flare fusion of a (B, k, D) window ordered oldest -> newest into (B, k*D)."""
    if window.dim() != 3:
        raise ValueError(f"expected a (B, k, D) window, got shape {tuple(window.shape)}")
    deltas = [window[:, i + 1] - window[:, i] for i in range(window.shape[1] - 1)]
    return torch.cat([*deltas, window[:, -1]], dim=1)


def policy_inputs(windows: Sequence[torch.Tensor], proprio: torch.Tensor | None = None) -> torch.Tensor:
    """The policy's input: fused history of each camera view (in order), then proprio. (B, F)."""
    parts = [fuse_history(window) for window in windows]
    if proprio is not None and proprio.shape[-1] > 0:
        parts.append(proprio.to(parts[0].dtype))
    return torch.cat(parts, dim=1)


def history_indices(episode_index: torch.Tensor, k: int) -> torch.Tensor:
    """(N, k) row indices of each row's window t-k+1..t, clamped at its episode's first row.

    Rows must be grouped by episode in time order (as LeRobot stores them).
    """
    if k < 1:
        raise ValueError(f"history window must be >= 1, got {k}")
    episode_index = torch.as_tensor(episode_index).long()
    n = episode_index.shape[0]
    rows = torch.arange(n)
    new_episode = torch.ones(n, dtype=torch.bool)
    new_episode[1:] = episode_index[1:] != episode_index[:-1]
    start = torch.cummax(torch.where(new_episode, rows, torch.zeros_like(rows)), dim=0).values
    offsets = torch.arange(k - 1, -1, -1)  # oldest first
    return torch.maximum(rows[:, None] - offsets[None, :], start[:, None])


class History:
    """The running window of B parallel episodes, one (B, k, D) tensor per camera.

    `reset` fills the window with the first frame repeated (the clamp of `history_indices`);
    `push` drops the oldest frame. Both return the windows for `policy_inputs`.
    """

    def __init__(self, k: int):
        if k < 1:
            raise ValueError(f"history window must be >= 1, got {k}")
        self.k = k
        self.windows: list[torch.Tensor] = []

    def reset(self, embeddings: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        self.windows = [e[:, None].repeat(1, self.k, 1) for e in embeddings]
        return self.windows

    def push(self, embeddings: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        self.windows = [torch.cat([w[:, 1:], e[:, None]], dim=1) for w, e in zip(self.windows, embeddings)]
        return self.windows

    def select(self, keep: torch.Tensor) -> None:
        """Keep only the episodes in `keep` (a bool mask or indices), e.g. when some finish early."""
        self.windows = [w[keep] for w in self.windows]


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------
@torch.inference_mode()
def encode_frames(encoder: Any, frames: np.ndarray | torch.Tensor, batch_size: int = 64) -> torch.Tensor:
    """(N, H, W, 3) uint8 frames -> (N, D) float32 [CLS] embeddings, in chunks of `batch_size`."""
    out = [encoder(encoder.preprocess(frames[i : i + batch_size])).float() for i in range(0, len(frames), batch_size)]
    return torch.cat(out) if out else torch.zeros(0, encoder.embed_dim)


def encoder_config(encoder: Any) -> dict[str, Any]:
    """The settings of an encoder that change its embeddings besides its weights (the preprocessing)."""
    config = getattr(encoder, "config", None)
    if config is not None and not isinstance(config, dict):
        from stp.config import to_dict

        config = to_dict(config)
    return {
        "class": type(encoder).__name__,
        "embed_dim": int(encoder.embed_dim),
        "image_size": _jsonable(encoder.image_size),
        "mean": _jsonable(encoder.mean),
        "std": _jsonable(encoder.std),
        "config": config,
    }


def encoder_fingerprint(encoder: Any) -> str:
    """The encoder's own `fingerprint` (stp.encoder.Encoder: weights + preprocessing) when it has one,
    else sha256 over its config and every tensor of its state dict (names, dtypes, shapes, bytes)."""
    if isinstance(getattr(encoder, "fingerprint", None), str):
        return encoder.fingerprint
    digest = hashlib.sha256(json.dumps(encoder_config(encoder), sort_keys=True, default=str).encode())
    for name, tensor in sorted(encoder.state_dict().items()):
        tensor = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}".encode())
        digest.update(tensor.view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def _jsonable(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.flatten().tolist()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    return value


# --------------------------------------------------------------------------------------------
# Demo datasets (LeRobot, the convention written by eval/demos.py)
# --------------------------------------------------------------------------------------------
def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


def read_info(root: str | Path) -> dict[str, Any]:
    if not is_dataset(root):
        raise DataError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    return json.loads((Path(root) / "meta" / "info.json").read_text())


def dataset_fingerprint(root: str | Path) -> str:
    """sha256 of the dataset's meta/info.json (features, counts, fps), its episode count, and its
    content-dependent metadata (meta/stats.json, meta/tasks.parquet, meta/episodes/): two collections
    with the same shape but other seeds have the same info.json, not the same statistics."""
    info = read_info(root)
    digest = hashlib.sha256((json.dumps(info, sort_keys=True) + f"|episodes={info.get('total_episodes')}").encode())
    meta = Path(root) / "meta"
    for path in [meta / "stats.json", meta / "tasks.parquet", *sorted((meta / "episodes").rglob("*.parquet"))]:
        if path.is_file():
            digest.update(str(path.relative_to(meta)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def read_columns(dataset: Any, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """Low-dimensional columns of every frame as numpy arrays (no image decoding)."""
    table = dataset.hf_dataset.with_format("numpy").select_columns(list(keys))[:]
    return {key: np.asarray(table[key]) for key in keys}


def iter_frames(dataset: Any, camera: str, chunk: int = 256):
    """Yield (n, H, W, 3) uint8 chunks of one camera's frames over the whole dataset, in row order."""
    key = image_key(camera)
    feature = dataset.meta.features.get(key)
    if feature is None:
        cameras = [k.removeprefix("observation.images.") for k in dataset.meta.features if k.startswith("observation.images.")]
        raise DataError(f"{dataset.root}: no camera {camera!r} (feature {key!r}); the dataset has {cameras}")
    n = dataset.num_frames
    if feature["dtype"] == "video":
        yield from _iter_video_frames(dataset, key)
        return
    images = dataset.hf_dataset.with_format("numpy").select_columns([key])
    for start in range(0, n, chunk):
        batch = np.asarray(images[start : start + chunk][key])
        if batch.dtype != np.uint8:  # images stored as float are in [0, 1]
            batch = (batch * 255).round().clip(0, 255).astype(np.uint8)
        yield batch


def _iter_video_frames(dataset: Any, key: str):
    """A video feature's frames, one decode call per episode (not one seek per frame), as uint8 (T, H, W, 3)."""
    columns = read_columns(dataset, ["episode_index", "timestamp"])
    episodes, timestamps = columns["episode_index"].reshape(-1), columns["timestamp"].reshape(-1)
    for episode in dict.fromkeys(episodes.tolist()):  # episodes in row order
        yield decode_episode_frames(dataset, episode, key, timestamps[episodes == episode])


@dataclass
class DemoData:
    """Everything BC needs from a demo dataset, one row per frame, grouped by episode in time order."""

    root: Path
    embeddings: dict[str, torch.Tensor]  # camera -> (N, D) float32
    proprio: torch.Tensor  # (N, P) float32 (`observation.state`)
    actions: torch.Tensor  # (N, A) float32
    episode_index: torch.Tensor  # (N,) int64
    cache_files: dict[str, Path]
    cache_hits: dict[str, bool]
    rows: torch.Tensor  # (N,) each row's index in the dataset (to find its frames, see `load_frames`)

    def select(self, rows: torch.Tensor) -> "DemoData":
        """The rows in `rows` (a bool mask or indices; whole episodes, to keep windows within them)."""
        return DemoData(self.root, {c: e[rows] for c, e in self.embeddings.items()}, self.proprio[rows],
                        self.actions[rows], self.episode_index[rows], self.cache_files, self.cache_hits, self.rows[rows])

    def first_episodes(self, count: int) -> "DemoData":
        """The first `count` episodes (in dataset order), e.g. the protocol's num_demos."""
        episodes = torch.unique_consecutive(self.episode_index)[:count]
        return self.select(torch.isin(self.episode_index, episodes))

    @property
    def num_episodes(self) -> int:
        return int(torch.unique(self.episode_index).numel())

    def inputs(self, cameras: Sequence[str], k: int, use_proprio: bool) -> torch.Tensor:
        """(N, F) policy inputs of every demo frame (the same `policy_inputs` as the rollouts)."""
        index = history_indices(self.episode_index, k)
        windows = [self.embeddings[camera][index] for camera in cameras]
        return policy_inputs(windows, self.proprio if use_proprio else None)


def data_files_signature(root: str | Path) -> str:
    """sha256 of the (path, size, mtime) of every file under the dataset's data/ and videos/: a frame file
    replaced, truncated or re-encoded since the embeddings were cached changes the cache key."""
    digest = hashlib.sha256()
    for folder in ("data", "videos"):
        for path in sorted((Path(root) / folder).rglob("*")):
            if path.is_file():
                stat = path.stat()
                digest.update(f"{path.relative_to(root)}|{stat.st_size}|{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def cache_key(encoder_hash: str, dataset_hash: str, camera: str, image_size: Any, precision: str = "fp32",
              files: str = "") -> str:
    fields = {"version": CACHE_VERSION, "encoder": encoder_hash, "dataset": dataset_hash, "camera": camera, "image_size": _jsonable(image_size)}
    if files:  # data_files_signature of the dataset
        fields["files"] = files
    if precision != "fp32":  # the encoder's inference precision; fp32 keys stay those of older caches
        fields["precision"] = precision
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def default_cache_dir() -> Path:
    """`$STP_CACHE/embeddings` (stp.io.cache_root)."""
    return cache_root() / "embeddings"


def embed_camera(
    encoder: Any,
    dataset: Any,
    camera: str,
    cache_dir: str | Path,
    encoder_hash: str | None = None,
    batch_size: int = 64,
    progress: bool = True,
) -> tuple[torch.Tensor, Path, bool]:
    """(N, D) embeddings of one camera of `dataset`, from the cache when the key matches.

    Returns (embeddings, cache file, hit). Writes are atomic (temp file + rename in the cache dir).
    """
    if hasattr(encoder, "embed_dataset"):  # a control row (eval/controls.py): read, not encoded, so not cached
        return encoder.embed_dataset(dataset, camera), Path(f"(no cache: {encoder.name})"), True
    encoder_hash = encoder_hash or encoder_fingerprint(encoder)
    dataset_hash = dataset_fingerprint(dataset.root)
    key = cache_key(encoder_hash, dataset_hash, camera, encoder.image_size, getattr(encoder, "precision", "fp32"),
                    data_files_signature(dataset.root))
    cache_dir = Path(cache_dir)
    path = cache_dir / f"{key[:32]}.safetensors"
    if path.is_file():
        embeddings = load_file(path)["embeddings"]
        if embeddings.shape[0] == dataset.num_frames:
            return embeddings, path, True
    from stp.progress import bar as progress_bar

    chunks = []
    bar = progress_bar(total=dataset.num_frames, desc=f"embed {Path(dataset.root).name}/{camera}", unit="frame", progress=progress)
    for frames in iter_frames(dataset, camera):
        chunks.append(encode_frames(encoder, frames, batch_size))
        bar.update(len(frames))
    bar.close()
    embeddings = torch.cat(chunks).contiguous()
    meta = {"key": key, "encoder": encoder_hash, "dataset": dataset_hash, "dataset_root": str(dataset.root),
            "camera": camera, "image_size": json.dumps(_jsonable(encoder.image_size)), "frames": str(len(embeddings)),
            "precision": getattr(encoder, "precision", "fp32")}
    cache_dir.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp:
        save_file({"embeddings": embeddings}, str(tmp), metadata=meta)
    write_text_atomic(path.with_suffix(".json"), json.dumps(meta, indent=1))
    return embeddings, path, False


def load_demos(
    encoder: Any,
    root: str | Path,
    cameras: Sequence[str],
    cache_dir: str | Path | None = None,
    encoder_hash: str | None = None,
    batch_size: int = 64,
    progress: bool = True,
    task: str | None = None,
) -> DemoData:
    """Embeddings (cached) of `cameras`, plus proprio, actions and episode index, of the demos at `root`.

    With `task`, only that task's rows of a multi-task dataset (the cache still covers every frame).
    """
    dataset = open_dataset(root)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    encoder_hash = encoder_hash or encoder_fingerprint(encoder)
    embeddings, files, hits = {}, {}, {}
    for camera in cameras:
        embeddings[camera], files[camera], hits[camera] = embed_camera(
            encoder, dataset, camera, cache_dir, encoder_hash, batch_size, progress
        )
    columns = read_columns(dataset, ["observation.state", "action", "episode_index", "task_index"])
    demos = DemoData(
        root=Path(root),
        embeddings=embeddings,
        proprio=torch.from_numpy(columns["observation.state"].astype(np.float32)).reshape(dataset.num_frames, -1),
        actions=torch.from_numpy(columns["action"].astype(np.float32)).reshape(dataset.num_frames, -1),
        episode_index=torch.from_numpy(columns["episode_index"].astype(np.int64)).reshape(-1),
        cache_files=files,
        cache_hits=hits,
        rows=torch.arange(dataset.num_frames),
    )
    return demos if task is None else demos.select(torch.from_numpy(task_rows(dataset, task, columns["task_index"])))


def task_rows(dataset: Any, task: str, task_index: np.ndarray) -> np.ndarray:
    """Bool mask of the rows of `task` (a clear error naming the dataset's tasks when it has none)."""
    tasks = dataset.meta.tasks  # DataFrame indexed by task string, column task_index
    if task not in tasks.index:
        raise DataError(f"{dataset.root}: no demos of task {task!r}; it holds {list(tasks.index)}")
    return np.asarray(task_index).reshape(-1) == int(tasks.loc[task, "task_index"])


def load_frames(root: str | Path, cameras: Sequence[str]) -> dict[str, np.ndarray]:
    """All frames of `cameras` as (N, H, W, 3) uint8 (end-to-end fine-tuning encodes them on the fly)."""
    dataset = open_dataset(root)
    return {camera: np.concatenate(list(iter_frames(dataset, camera))) for camera in cameras}
