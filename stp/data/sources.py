"""Frame sources: where clips come from, behind one small interface.

A `FrameSource` holds a list of `Clip`s (one video file, one EgoClip narration clip, or one
LeRobot episode seen through one camera) and reads frames of a clip by index:

    source = VideoFolderSource("/data/videos")
    clip = source.clips[0]                      # Clip(source, clip_id, num_frames, fps)
    frames = source.read_frames(clip, [0, 16])  # list of (H, W, 3) uint8 arrays

Sources check what they can when they are opened (the path exists, files decode, manifest rows
point somewhere) and skip what cannot be read, counting each reason in `source.skipped`. A read
that fails later (a file that breaks at read time) raises, and `ClipDataset` replaces the sample.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from stp.data.lerobot import decode_episode_frames, is_dataset, open_dataset
from stp.errors import DataError
from stp.io import atomic_write, cache_root

log = logging.getLogger(__name__)

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".webm", ".mov")
EGOCLIP_COLUMNS = ("video_uid", "narration_source", "narration_ind", "length")
INDEX_VERSION = 1


@dataclass(frozen=True)
class Clip:
    """One stretch of consecutive frames: a video, an EgoClip clip, a LeRobot episode x camera."""

    source: str  # the source's path, for messages
    clip_id: str  # unique within the source: relative path, `{video_uid}/{source}_{ind}_clip`, `episode_3/observation.images.top`
    num_frames: int
    fps: float
    ref: Any = field(default=None, compare=False, repr=False)  # source-private address of the clip


class ClipTable(Sequence[Clip]):
    """Clips stored column-wise in numpy arrays. A 3.8M-row manifest stays two buffers instead of
    millions of Python objects, which forked DataLoader workers would each copy as they touch
    their reference counts."""

    def __init__(self, source: str, clip_ids: Sequence[str], lengths: Sequence[int], fps: float):
        self.source, self.fps = source, fps
        self.ids = np.array([c.encode() for c in clip_ids], dtype=bytes)
        self.lengths = np.asarray(lengths, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.lengths)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        return Clip(self.source, self.ids[index].decode(), int(self.lengths[index]), self.fps)


class FrameSource:
    """Base class: `clips`, `skipped` (reason -> count), `read_frames`, optionally `read_actions`."""

    name: str
    clips: Sequence[Clip]
    skipped: Counter
    has_actions: bool = False

    def clip_lengths(self) -> np.ndarray:
        """Frames per clip, in `clips` order."""
        if isinstance(self.clips, ClipTable):
            return self.clips.lengths
        return np.asarray([c.num_frames for c in self.clips], dtype=np.int64)

    def read_frames(self, clip: Clip, indices: Sequence[int]) -> list[np.ndarray]:
        raise NotImplementedError

    def read_actions(self, clip: Clip, indices: Sequence[int]) -> np.ndarray:
        raise DataError(f"{self.name}: this source has no actions")

    has_states = False

    def read_states(self, clip: Clip, indices: Sequence[int]) -> np.ndarray:
        raise DataError(f"{self.name}: this source has no privileged state (observation.environment_state)")

    @property
    def num_seen(self) -> int:
        """Clips found, readable or not (the denominator of the unreadable fraction)."""
        return len(self.clips) + sum(self.skipped.values())

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, clips={len(self.clips)}, skipped={dict(self.skipped)})"


def _check_path(path: str | Path, what: str) -> Path:
    path = Path(path).expanduser()
    if not str(path):
        raise DataError(f"{what}: no path given")
    if not path.exists():
        raise DataError(f"{what}: path {str(path)!r} does not exist")
    return path


MAX_LOGGED_SKIPS = 20  # per source and reason; the rest are only counted (a 3.8M-row manifest can miss many)


def _skip(skipped: Counter, reason: str, name: str, detail: str) -> None:
    skipped[reason] += 1
    if skipped[reason] <= MAX_LOGGED_SKIPS:
        log.warning("skipping %s (%s): %s [%d %s so far]", name, reason, detail, skipped[reason], reason)
    if skipped[reason] == MAX_LOGGED_SKIPS:
        log.warning("further %r skips of this source are counted but not logged one by one", reason)


# ---------------------------------------------------------------------------------------------
# A folder tree of video files, decoded with PyAV
# ---------------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """`{cache_root()}/index` (stp.io.cache_root): video frame-count indices live here."""
    return cache_root() / "index"


def probe_video(path: Path) -> dict[str, Any]:
    """Frame count, fps and timing of the first video stream, read from the container headers
    (mp4/mov carry the frame count) or, when absent, by demuxing packets once (no decoding)."""
    import av

    with av.open(str(path)) as container:
        if not container.streams.video:
            raise DataError("no video stream")
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        if not rate:
            raise DataError("no frame rate")
        num_frames = int(stream.frames or 0)
        if num_frames <= 0:
            num_frames = sum(1 for packet in container.demux(stream) if packet.size > 0 and packet.pts is not None)
        if num_frames <= 0:
            raise DataError("no frames")
        # Decode the first frame: catches files whose headers parse but whose data does not.
        container.seek(0)
        first = next(container.decode(stream), None)
        if first is None:
            raise DataError("no decodable frame")
        return {
            "frames": num_frames,
            "fps": float(rate),
            "time_base": [stream.time_base.numerator, stream.time_base.denominator],
            "start": int(stream.start_time if stream.start_time is not None else (first.pts or 0)),
            "height": first.height,
            "width": first.width,
        }


class VideoFolderSource(FrameSource):
    """Every video file under `path` (or `path` itself when it is a file) is a clip.

    Frame counts are read once per file and cached in a JSON index under `cache_dir`
    (keyed by the absolute folder path; entries are re-probed when a file's size or mtime
    changes), so nothing is written next to the user's videos. Frame `i` is the frame shown at
    `start + i / fps`; reads seek to the keyframe before the first wanted frame and decode forward.
    """

    def __init__(self, path: str | Path, cache_dir: str | Path | None = None, extensions: Sequence[str] = VIDEO_EXTENSIONS):
        root = _check_path(path, "videos source").resolve()
        self.name = str(root)
        self.skipped = Counter()
        extensions = tuple(e.lower() if e.startswith(".") else "." + e.lower() for e in extensions)
        if root.is_file():
            files, base = [root], root.parent
        else:
            files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in extensions)
            base = root
        if not files:
            raise DataError(f"videos source {str(root)!r}: no video files ({', '.join(extensions)}) found")
        cache_dir = Path(cache_dir).expanduser() if cache_dir else default_cache_dir()
        self.index_path = cache_dir / f"videos-{hashlib.sha1(str(root).encode()).hexdigest()[:16]}.json"
        index = self._load_index()
        entries, changed = {}, False
        progress = _progress(files, desc=f"indexing {root.name}", min_count=50)
        for file in progress:
            rel = str(file.relative_to(base))
            stat = file.stat()
            entry = index.get(rel)
            if entry is None or entry.get("size") != stat.st_size or entry.get("mtime_ns") != stat.st_mtime_ns:
                try:
                    entry = probe_video(file)
                except Exception as error:  # noqa: BLE001 - any decoder failure means "unreadable"
                    entry = {"error": f"{type(error).__name__}: {error}"}
                entry.update(size=stat.st_size, mtime_ns=stat.st_mtime_ns)
                changed = True
            entries[rel] = entry
        if changed or set(entries) != set(index):
            self._save_index(entries)
        self.clips = []
        for rel, entry in entries.items():
            if "error" in entry:
                _skip(self.skipped, "unreadable", str(base / rel), entry["error"])
                continue
            ref = (str(base / rel), entry["time_base"], entry["start"])
            self.clips.append(Clip(self.name, rel, entry["frames"], entry["fps"], ref))

    def _load_index(self) -> dict[str, Any]:
        try:
            data = json.loads(self.index_path.read_text())
        except (OSError, ValueError):
            return {}
        if data.get("version") != INDEX_VERSION or data.get("root") != self.name:
            return {}
        return data.get("files", {})

    def _save_index(self, entries: dict[str, Any]) -> None:
        """Atomic write (temp file + rename): concurrent ranks never see half an index."""
        try:
            with atomic_write(self.index_path) as tmp, open(tmp, "w") as handle:
                json.dump({"version": INDEX_VERSION, "root": self.name, "files": entries}, handle)
        except OSError as error:
            log.warning("could not write the video index %s: %s (it will be rebuilt next time)", self.index_path, error)

    def read_frames(self, clip: Clip, indices: Sequence[int]) -> list[np.ndarray]:
        import av

        path, (num, den), start = clip.ref
        ticks_per_frame = den / (num * clip.fps)  # stream time-base ticks between frames
        wanted = sorted(set(int(i) for i in indices))
        if wanted[0] < 0 or wanted[-1] >= clip.num_frames:
            raise IndexError(f"{path}: frames {wanted} outside [0, {clip.num_frames})")
        out: dict[int, np.ndarray] = {}
        with av.open(path) as container:
            stream = container.streams.video[0]
            decoder, position = None, None  # position: index of the last decoded frame
            for index in wanted:
                target = start + index * ticks_per_frame
                if decoder is None or position is None or index <= position or index - position > 64:
                    container.seek(int(target), stream=stream, backward=True, any_frame=False)
                    decoder = container.decode(stream)
                for frame in decoder:
                    pts = frame.pts if frame.pts is not None else target
                    position = round((pts - start) / ticks_per_frame)
                    if pts >= target - ticks_per_frame / 2:
                        out[index] = frame.to_ndarray(format="rgb24")
                        break
                else:
                    raise IndexError(f"{path}: frame {index} is past the end of the stream")
        return [out[int(i)] for i in indices]


# ---------------------------------------------------------------------------------------------
# The released STP layout: EgoClip manifest + pre-extracted PNG frames
# ---------------------------------------------------------------------------------------------


def egoclip_clip_id(row: dict[str, str]) -> str:
    """`{video_uid}/{narration_source}_{narration_ind}_clip`, the released frame-folder name."""
    return f"{row['video_uid']}/{row['narration_source']}_{row['narration_ind']}_clip"


class EgoClipSource(FrameSource):
    """An EgoClip-style manifest CSV (`video_uid`, `narration_source`, `narration_ind`,
    `clip_text`, `length`, ...; tab- or comma-separated) with frames extracted as
    `{root}/{video_uid}/{narration_source}_{narration_ind}_clip/{idx}.png`, `idx` from 0
    (as the released `tools/prepare_ego4d_frames.py` writes them); `length` is frames per clip.

    Rows whose folder is missing or whose `length` is not a positive integer are skipped and
    counted (`verify_files=False` skips the folder check for very large manifests; a missing
    frame is then found at read time and the sample replaced).
    """

    def __init__(self, root: str | Path, manifest: str | Path | None, fps: float = 30.0, verify_files: bool = True):
        root = _check_path(root, "egoclip source (frame root)")
        if not root.is_dir():
            raise DataError(f"egoclip source: frame root {str(root)!r} is not a folder")
        if not manifest:
            raise DataError(f"egoclip source {str(root)!r}: no manifest CSV given (key `manifest`)")
        manifest = _check_path(manifest, "egoclip source (manifest)")
        self.name, self.root, self.manifest = str(root), root, manifest
        self.skipped = Counter()
        with open(manifest, newline="") as handle:
            sample = handle.read(4096)
            handle.seek(0)
            delimiter = "\t" if sample.count("\t") > sample.count(",") else ","
            reader = csv.DictReader(handle, delimiter=delimiter)
            missing = [c for c in EGOCLIP_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise DataError(
                    f"egoclip manifest {str(manifest)!r}: missing column(s) {', '.join(missing)} "
                    f"(found {reader.fieldnames}); expected {', '.join(EGOCLIP_COLUMNS)}"
                )
            clip_ids, lengths, rows = [], [], 0
            for line, row in enumerate(reader, start=2):
                rows += 1
                clip_id = egoclip_clip_id(row)
                try:
                    length = int(float(row["length"]))
                    if length <= 0:
                        raise ValueError
                except (TypeError, ValueError):
                    _skip(self.skipped, "bad length", f"{manifest}:{line}", f"length {row['length']!r} is not a positive integer")
                    continue
                if verify_files and not (root / clip_id).is_dir():
                    _skip(self.skipped, "unreadable", f"{manifest}:{line}", f"frame folder {str(root / clip_id)!r} does not exist")
                    continue
                clip_ids.append(clip_id)
                lengths.append(length)
        if not rows:
            raise DataError(f"egoclip manifest {str(manifest)!r} has no rows")
        self.clips = ClipTable(self.name, clip_ids, lengths, fps)

    def read_frames(self, clip: Clip, indices: Sequence[int]) -> list[np.ndarray]:
        from PIL import Image

        folder = self.root / clip.clip_id
        frames = []
        for index in indices:
            with Image.open(folder / f"{int(index)}.png") as image:
                frames.append(np.asarray(image.convert("RGB")))
        return frames


# ---------------------------------------------------------------------------------------------
# LeRobot datasets (v3.0, local root, offline)
# ---------------------------------------------------------------------------------------------


STATE_KEY = "observation.environment_state"


class LeRobotSource(FrameSource):
    """Every episode x camera of a local LeRobot v3.0 dataset is a clip; `camera_keys` picks
    cameras (`observation.images.*`; empty: all). Videos decode with PyAV; image features are
    read from the parquet rows. When the dataset has `action`, `read_actions` returns them.

    The `LeRobotDataset` handle is opened lazily in each process (DataLoader workers, DDP ranks)
    and dropped when the source is pickled.
    """

    def __init__(self, root: str | Path, camera_keys: Sequence[str] = (), repo_id: str | None = None):
        root = _check_path(root, "lerobot source")
        if not is_dataset(root):
            raise DataError(f"lerobot source {str(root)!r}: no meta/info.json (not a LeRobot v3.0 dataset root)")
        self.name, self.root = str(root), root
        self.repo_id = repo_id or f"local/{root.name}"
        self.skipped = Counter()
        self._dataset = None
        self._state_stats: tuple[np.ndarray, np.ndarray] | None = None  # read_states: mean, std
        ds = self.dataset
        meta = ds.meta
        available = list(meta.camera_keys)
        if not available:
            raise DataError(f"lerobot source {self.name!r}: the dataset has no camera features")
        unknown = [k for k in camera_keys if k not in available]
        if unknown:
            raise DataError(f"lerobot source {self.name!r}: camera key(s) {unknown} not in the dataset (has {available})")
        self.camera_keys = list(camera_keys) or available
        self.video_keys = set(meta.video_keys)
        self.has_actions = "action" in meta.features
        self.has_states = STATE_KEY in meta.features
        self.clips = []
        for ep in range(meta.total_episodes):
            episode = meta.episodes[ep]
            length = int(episode["length"])
            for key in self.camera_keys:
                ref = (ep, key, int(episode["dataset_from_index"]))
                self.clips.append(Clip(self.name, f"episode_{ep}/{key}", length, float(meta.fps), ref))
        if not self.clips:
            raise DataError(f"lerobot source {self.name!r}: the dataset has no episodes")

    @property
    def dataset(self):
        if self._dataset is None:
            self._dataset = open_dataset(self.root, self.repo_id)
            self._columns = {}
        return self._dataset

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_dataset"] = None
        state["_columns"] = {}
        return state

    def _column(self, key: str, rows: list[int]) -> list:
        """Raw values of one parquet column (PIL images for image features), without the other columns."""
        if key not in self._columns:
            self._columns[key] = self.dataset.hf_dataset.select_columns([key]).with_format(None)
        return self._columns[key][rows][key]

    def read_frames(self, clip: Clip, indices: Sequence[int]) -> list[np.ndarray]:
        ep, key, first_row = clip.ref
        if min(indices) < 0 or max(indices) >= clip.num_frames:
            raise IndexError(f"{self.name} {clip.clip_id}: frames {list(indices)} outside [0, {clip.num_frames})")
        ds = self.dataset
        if key in self.video_keys:
            return list(decode_episode_frames(ds, ep, key, [int(i) / clip.fps for i in indices]))
        images = self._column(key, [first_row + int(i) for i in indices])
        return [np.asarray(image.convert("RGB")) for image in images]

    def read_actions(self, clip: Clip, indices: Sequence[int]) -> np.ndarray:
        if not self.has_actions:
            raise DataError(f"lerobot source {self.name!r}: the dataset has no `action` feature")
        _, _, first_row = clip.ref
        actions = self._column("action", [first_row + int(i) for i in indices])
        return np.asarray(actions, dtype=np.float32).reshape(len(indices), -1)

    def read_states(self, clip: Clip, indices: Sequence[int]) -> np.ndarray:
        """The frames' privileged state, standardised by the dataset's statistics (meta/stats.json), so
        every dimension weighs the same in a regression loss (the positive-control objective)."""
        if not self.has_states:
            raise DataError(f"lerobot source {self.name!r}: the dataset has no `{STATE_KEY}` feature")
        _, _, first_row = clip.ref
        states = np.asarray(self._column(STATE_KEY, [first_row + int(i) for i in indices]), dtype=np.float32)
        if self._state_stats is None:  # once per process: the statistics are constant
            stats = self.dataset.meta.stats[STATE_KEY]
            self._state_stats = (np.asarray(stats["mean"], np.float32), np.maximum(np.asarray(stats["std"], np.float32), 1e-6))
        mean, std = self._state_stats
        return ((states.reshape(len(indices), -1) - mean) / std).astype(np.float32)


def _progress(items: list, desc: str, min_count: int):
    if len(items) < min_count:
        return items
    from stp.progress import bar

    return bar(items, desc=desc, unit="file")


def open_source(kind: str, path: str, manifest: str | None = None, camera_keys: Sequence[str] = (),
                repo_id: str | None = None, fps: float | None = None, verify_files: bool = True,
                cache_dir: str | Path | None = None) -> FrameSource:
    """Open one source by kind: "videos", "egoclip" or "lerobot"."""
    if kind == "videos":
        return VideoFolderSource(path, cache_dir=cache_dir)
    if kind == "egoclip":
        return EgoClipSource(path, manifest, fps=fps or 30.0, verify_files=verify_files)
    if kind == "lerobot":
        return LeRobotSource(path, camera_keys=camera_keys, repo_id=repo_id)
    raise DataError(f"unknown source kind {kind!r}; expected one of videos, egoclip, lerobot")


__all__ = [
    "Clip", "ClipTable", "DataError", "EgoClipSource", "FrameSource", "LeRobotSource", "VideoFolderSource",
    "VIDEO_EXTENSIONS", "default_cache_dir", "egoclip_clip_id", "open_source", "probe_video",
]
