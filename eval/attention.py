"""[CLS] attention maps of frozen encoders (the STP paper's Figure 4) and `stp attention`.

For a layer (the last by default) the map is the attention of the [CLS] query over the patch keys:
row 0 of softmax(QK^T / sqrt(d)) per head, with the CLS key's column dropped and the remaining
weights renormalised to sum to 1 over the patches; then averaged over heads, min-max normalised,
upsampled to the image and overlaid with a colour map. It reads the encoder's own opt-in attention
capture (stp.models.vit.Attention), so no attention code is duplicated and nothing is paid when off.
Encoders without a [CLS] token (MaskViT's mean-pooled trunk) use the mean over all queries instead.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from stp.config import Shortcut, add_config_arguments, config_from_args
from stp.data.lerobot import open_dataset
from stp.encoder import Encoder
from stp.errors import ConfigError, DataError
from stp.io import writable_folder


@torch.no_grad()
def attention_maps(encoder: Encoder, images: torch.Tensor, layer: int = -1) -> torch.Tensor:
    """(B, heads, h, w) attention of the [CLS] query over the patches of `layer`, each head summing to 1."""
    backbone = encoder.backbone
    blocks = backbone.blocks
    if not -len(blocks) <= layer < len(blocks):
        raise ConfigError(f"layer {layer} is out of range for {encoder.name} with {len(blocks)} blocks "
                          f"(expected {-len(blocks)}..{len(blocks) - 1})")
    index = layer % len(blocks)
    backbone.set_attention_capture(True, layers=[index])
    try:
        encoder(images)
        weights = blocks[index].attn.attention_weights  # (B, heads, N, N)
    finally:
        backbone.set_attention_capture(False)
    if weights is None:
        raise RuntimeError(f"layer {index} captured no attention (does this encoder use its ViT blocks?)")
    grid = getattr(backbone, "grid_size", None)
    has_cls = getattr(backbone, "has_cls_token", True)
    if has_cls:
        cls_row = weights[:, :, 0, 1:]  # drop the CLS key, renormalise over patches
        maps = cls_row / cls_row.sum(dim=-1, keepdim=True).clamp_min(1e-12)
    else:
        maps = weights.mean(dim=2)
        maps = maps / maps.sum(dim=-1, keepdim=True)
    h, w = grid if grid is not None else (int(maps.shape[-1] ** 0.5),) * 2
    return maps.reshape(maps.shape[0], maps.shape[1], h, w)


def minmax(maps: torch.Tensor) -> torch.Tensor:
    """Normalise each map to [0, 1] over its last two dimensions."""
    low = maps.amin(dim=(-2, -1), keepdim=True)
    high = maps.amax(dim=(-2, -1), keepdim=True)
    return (maps - low) / (high - low).clamp_min(1e-12)


def upsample(maps: torch.Tensor, size: tuple[int, int], mode: str = "bicubic") -> torch.Tensor:
    """(B, h, w) -> (B, H, W), clipped to [0, 1] (bicubic overshoots)."""
    if mode not in ("bilinear", "bicubic"):
        raise ValueError(f"mode must be bilinear or bicubic, got {mode!r}")
    return F.interpolate(maps.unsqueeze(1), size=size, mode=mode, align_corners=False)[:, 0].clamp(0, 1)


def overlay(image: np.ndarray, heat: np.ndarray, alpha: float = 0.5, cmap: str = "inferno") -> np.ndarray:
    """Blend a [0, 1] heat map (H, W) into a uint8 image (H, W, 3) with a matplotlib colour map."""
    from matplotlib import colormaps

    colours = colormaps[cmap](heat)[..., :3]
    blended = (1 - alpha) * image.astype(np.float32) / 255.0 + alpha * colours
    return (blended.clip(0, 1) * 255).round().astype(np.uint8)


def encoder_heatmaps(encoder: Encoder, frames: np.ndarray, layer: int = -1, mode: str = "bicubic") -> tuple[np.ndarray, np.ndarray]:
    """uint8 frames (B, H, W, 3) -> (head-mean maps on the patch grid (B, h, w), upsampled heat maps (B, H, W))."""
    maps = attention_maps(encoder, encoder.preprocess(frames), layer).mean(dim=1)
    heat = upsample(minmax(maps), frames.shape[1:3], mode)
    return maps.cpu().numpy(), heat.cpu().numpy()


def save_grid(rows: Sequence[tuple[str, Sequence[np.ndarray]]], column_labels: Sequence[str], path: Path,
              cmap: str = "inferno", title: str = "") -> None:
    """One PNG: rows = encoders (labelled), columns = images (labelled), a colour bar for the heat maps'
    scale (each map min-max normalised over its image) and `title` (which attention is drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    n_rows, n_cols = len(rows), len(rows[0][1])
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(2.2 * n_cols + 0.9, 2.2 * n_rows + (0.4 if title else 0)),
                             squeeze=False, layout="constrained")
    for r, (label, images) in enumerate(rows):
        for c, image in enumerate(images):
            ax = axes[r, c]
            ax.imshow(image)
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(label, fontsize=9)
            if r == 0:
                ax.set_title(column_labels[c], fontsize=9)
    colourbar = fig.colorbar(ScalarMappable(Normalize(0, 1), cmap), ax=axes[1:, :] if n_rows > 1 else axes, fraction=0.04,
                             pad=0.02, shrink=0.9)
    colourbar.set_label("attention (per image: min 0, max 1)", fontsize=8)
    colourbar.ax.tick_params(labelsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Where the images come from
# --------------------------------------------------------------------------------------------
def images_from_files(paths: Sequence[str]) -> tuple[list[np.ndarray], list[str]]:
    from PIL import Image

    frames = []
    for path in paths:
        try:
            frames.append(np.asarray(Image.open(path).convert("RGB")))
        except (OSError, ValueError) as error:
            raise DataError(f"cannot read image {path}: {error}") from None
    return frames, [Path(p).name for p in paths]


def images_from_video(path: str, indices: Sequence[int]) -> tuple[list[np.ndarray], list[str]]:
    import av

    wanted = set(indices)
    frames: dict[int, np.ndarray] = {}
    try:
        with av.open(path) as container:
            for i, frame in enumerate(container.decode(video=0)):
                if i in wanted:
                    frames[i] = frame.to_ndarray(format="rgb24")
                if len(frames) == len(wanted):
                    break
    except (av.error.FFmpegError, OSError) as error:
        raise DataError(f"cannot decode video {path}: {error}") from None
    missing = sorted(wanted - set(frames))
    if missing:
        raise DataError(f"video {path} has no frames {missing}")
    return [frames[i] for i in indices], [f"frame {i}" for i in indices]


def images_from_dataset(root: str, camera: str | None, indices: Sequence[int]) -> tuple[list[np.ndarray], list[str]]:
    dataset = open_dataset(root)
    keys = [k for k in dataset.meta.camera_keys]
    key = camera if camera is not None else keys[0]
    if key not in keys:
        raise DataError(f"dataset {root} has no camera {key!r}; cameras: {keys}")
    bad = [int(i) for i in indices if not 0 <= int(i) < dataset.num_frames]
    if bad:
        raise DataError(f"dataset {root} has {dataset.num_frames} frames (0..{dataset.num_frames - 1}); no frames {bad}")
    frames = []
    for i in indices:
        image = dataset[int(i)][key]  # (3, H, W) float in [0, 1]
        frames.append((image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
    return frames, [f"{Path(root).name}[{i}]" for i in indices]


def images_from_suite(suite_name: str, task: str, seeds: Sequence[int], camera: str | None, image_size: int) -> tuple[list[np.ndarray], list[str]]:
    from eval.suites import get_suite

    suite = get_suite(suite_name)
    suite.check_tasks(task)
    protocol = suite.protocol("cpu")
    camera = camera or protocol.cameras[0]
    frames = []
    with suite.make_env(task, cameras=(camera,), image_size=image_size, render=protocol.render) as env:
        for seed in seeds:
            frames.append(env.reset(seed).images[camera])
    return frames, [f"{task} seed {s}" for s in seeds]


@dataclass
class AttentionConfig:
    """What `stp attention` draws (configs/attention/default.yaml + overrides). Images: one of
    `images` (files), `video` + `frames`, `dataset` + `frames` (+ `camera`), or `task` (+ `suite`, `seeds`)."""

    encoders: tuple[str, ...] = ()  # checkpoints or specs (random:vit_tiny_patch16 for a random init)
    labels: tuple[str, ...] = ()  # row labels, one per encoder (default: file names)
    images: tuple[str, ...] = ()  # image files
    video: str = ""  # a video file (with frames)
    dataset: str = ""  # a LeRobot dataset root (with frames, camera)
    task: str = ""  # render the initial scenes of a suite task
    frames: tuple[int, ...] = (0,)  # frame indices of video / dataset
    camera: str | None = None  # dataset / task camera (default: the first)
    suite: str = "metaworld"  # suite of task
    seeds: tuple[int, ...] = (100, 101, 102, 103)  # scene seeds of task
    image_size: int = 224  # render size for `task`
    encoder_image_size: int | None = None  # resize every encoder's position embedding to this size
    layer: int = -1  # block whose [CLS] attention is drawn (-1: the last)
    mode: str = "bicubic"  # bilinear | bicubic
    alpha: float = 0.5  # heat-map opacity over the image
    cmap: str = "inferno"  # matplotlib colour map of the heat maps (perceptually uniform: inferno, viridis, magma)
    out: str = "runs/attention"  # output folder: attention.png, attention_maps.npz

    def validate(self) -> None:
        if not self.encoders:
            raise ValueError("give at least one encoder (--encoder PATH or encoders=[...])")
        if not (self.images or self.video or self.dataset or self.task):
            raise ValueError("give images: --images FILES, --video FILE --frames ..., --dataset ROOT --frames ..., or --task TASK")
        if self.labels and len(self.labels) != len(self.encoders):
            raise ValueError(f"labels has {len(self.labels)} names for {len(self.encoders)} encoders")
        if self.mode not in ("bilinear", "bicubic"):
            raise ValueError(f"mode must be bilinear or bicubic, got {self.mode!r}")


def run_attention(cfg: AttentionConfig) -> Path:
    """Draw the grid of `cfg`; returns the PNG's path."""
    from stp import load_encoder

    out = writable_folder(cfg.out, "--out")  # before the (slow) rendering and encoders
    if cfg.images:
        frames, labels = images_from_files(list(cfg.images))
    elif cfg.video:
        frames, labels = images_from_video(cfg.video, cfg.frames)
    elif cfg.dataset:
        frames, labels = images_from_dataset(cfg.dataset, cfg.camera, cfg.frames)
    else:
        frames, labels = images_from_suite(cfg.suite, cfg.task, cfg.seeds, cfg.camera, cfg.image_size)
    size = min(min(f.shape[:2]) for f in frames)
    frames = [f[: size, : size] if f.shape[:2] != (size, size) else f for f in frames]
    batch = np.stack(frames)
    names = list(cfg.labels) or [Path(p).stem if not p.startswith("random:") else p for p in cfg.encoders]
    rows, raw = [("input", list(batch))], {}
    for name, path in zip(names, cfg.encoders):
        encoder = load_encoder(path, image_size=cfg.encoder_image_size) if cfg.encoder_image_size else load_encoder(path)
        maps, heat = encoder_heatmaps(encoder, batch, cfg.layer, cfg.mode)
        raw[name] = maps
        depth = len(encoder.backbone.blocks)
        rows.append((f"{name}\nblock {cfg.layer % depth + 1} of {depth}", [overlay(frame, h, cfg.alpha, cfg.cmap) for frame, h in zip(batch, heat)]))
    save_grid(rows, labels, out / "attention.png", cfg.cmap,
              "[CLS] attention over the patches, mean of the heads (each row names its block)")
    np.savez(out / "attention_maps.npz", **raw, labels=np.array(labels))
    print(f"wrote {out / 'attention.png'} and {out / 'attention_maps.npz'} ({len(cfg.encoders)} encoders x {len(labels)} images)")
    return out / "attention.png"


SHORTCUTS = (
    Shortcut("--encoder", "encoders", "checkpoint, run folder (its latest) or random:vit_tiny_patch16 for a random init", "append", metavar="ENCODER"),
    Shortcut("--labels", "labels", "row labels, one per --encoder", "list", metavar="LABEL"),
    Shortcut("--images", "images", "image files", "list", metavar="IMAGE"),
    Shortcut("--video", "video", "a video file (with --frames)"),
    Shortcut("--dataset", "dataset", "a LeRobot dataset root (with --frames, --camera)"),
    Shortcut("--task", "task", "render the initial scenes of a suite task (with --suite, --seeds)"),
    Shortcut("--frames", "frames", "frame indices", "list", int, metavar="INDEX"),
    Shortcut("--camera", "camera", "camera"),
    Shortcut("--suite", "suite", "suite of --task"),
    Shortcut("--seeds", "seeds", "scene seeds of --task", "list", int, metavar="SEED"),
    Shortcut("--image-size", "image_size", "render size for --task", type=int, metavar="PX"),
    Shortcut("--encoder-image-size", "encoder_image_size", "resize every encoder's position embedding to this size", type=int, metavar="PX"),
    Shortcut("--out", "out", "output folder"),
)


def _main(args: argparse.Namespace) -> int:
    run_attention(config_from_args(AttentionConfig, args))
    return 0


STP_COMMANDS = {"attention": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """[CLS] attention maps of encoders, as a PNG grid."""
    add_config_arguments(parser, "attention/default", SHORTCUTS, "layer=-2 alpha=0.4 cmap=viridis", cls=AttentionConfig)
    parser.set_defaults(func=_main)
