"""`DataConfig` (embedded in the training config), `build_dataset` and `make_loader`.

    data:
      sources:
        - {kind: videos, path: ~/videos}
        - {kind: egoclip, path: /data/ego4d_frames, manifest: /data/egoclip.csv}
        - {kind: lerobot, path: runs/demos/metaworld/assembly, camera_keys: [observation.images.top]}
      image_size: 112
      num_frames: 2
      frame_interval: 16
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import torch

from stp.data.dataset import ClipDataset
from stp.data.sources import DataError, open_source
from stp.data.transforms import IMAGENET_MEAN, IMAGENET_STD, INTERPOLATIONS

log = logging.getLogger(__name__)

SOURCE_KINDS = ("videos", "egoclip", "lerobot")


@dataclass
class SourceConfig:
    kind: str  # "videos" | "egoclip" | "lerobot"
    path: str  # video folder (or file) / EgoClip frame root / LeRobot dataset root
    manifest: str | None = None  # egoclip: the manifest CSV
    camera_keys: list[str] = field(default_factory=list)  # lerobot: cameras to use; empty = all
    repo_id: str | None = None  # lerobot: repo id recorded in the dataset (default local/{folder name})
    fps: float | None = None  # egoclip: frame rate of the extracted frames (default 30, Ego4D's)
    verify_files: bool = True  # egoclip: check every row's frame folder exists when opening


@dataclass
class AugmentConfig:
    enabled: bool = True  # RandomResizedCrop + flip on the training frames (the same crop for every frame of a sample)
    scale: tuple[float, float] = (0.8, 1.0)  # RandomResizedCrop area fraction (STP release: 0.8-1)
    ratio: tuple[float, float] = (3 / 4, 4 / 3)  # RandomResizedCrop aspect-ratio range
    hflip: float = 0.5  # probability of a horizontal flip
    interpolation: str = "bicubic"  # the release uses bicubic (interpolation=3); or "bilinear"


@dataclass
class DataConfig:
    sources: list[SourceConfig] = field(default_factory=list)  # [{kind: videos|egoclip|lerobot, path: ...}]; `--data PATH` fills it; empty: the default corpus
    image_size: int = 224  # square training resolution (px)
    num_frames: int = 2  # STP 2, MAE 1, MaskViT 16
    frame_interval: int = 16  # frames between consecutive sampled frames (STP: 16; post-pre-training: 4)
    interval_range: tuple[int, int] | None = None  # draw the interval per sample from [low, high] instead
    sampling: str = "released"  # "released" (STP release's long/short-clip rule) or "fixed" (always exactly the interval)
    alpha: float = 0.3  # released rule: span factor for clips of <= 60 frames
    frames_per_sample: int = 0  # 0: one sample per clip per epoch (EgoClip); N: a clip of n frames gives n // N
    with_actions: bool = False  # return each frame's action (LeRobot sources with `action`)
    with_states: bool = False  # return each frame's standardised privileged state (LeRobot observation.environment_state)
    state_dim: int | None = None  # zero-pad every state to this size (sources of different state sizes share one batch)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    mean: tuple[float, float, float] = IMAGENET_MEAN  # normalisation mean (ImageNet)
    std: tuple[float, float, float] = IMAGENET_STD  # normalisation std (ImageNet)
    max_unreadable_fraction: float = 0.1  # stop at start when more of a source's clips than this are unreadable
    num_workers: int = 4  # DataLoader worker processes (0: load in the main process)
    cache_dir: str | None = None  # video frame-count index (default $STP_CACHE/index, see stp.io.cache_root)

    def validate(self, require_sources: bool = True) -> None:
        """Raise ValueError naming the key of the first bad value (`require_sources=False` for a config
        whose sources are filled in later, e.g. from `--data` or the default corpus)."""
        if require_sources and not self.sources:
            raise ValueError("data.sources is empty: give at least one {kind, path}")
        for k, source in enumerate(self.sources):
            if source.kind not in SOURCE_KINDS:
                raise ValueError(f"data.sources[{k}].kind is {source.kind!r}; expected one of {', '.join(SOURCE_KINDS)}")
            if not source.path:
                raise ValueError(f"data.sources[{k}].path is empty")
            if source.kind == "egoclip" and not source.manifest:
                raise ValueError(f"data.sources[{k}].manifest is required for kind egoclip")
        checks = [
            ("image_size", self.image_size >= 1),
            ("num_frames", self.num_frames >= 1),
            ("frame_interval", self.frame_interval >= 1),
            ("sampling", self.sampling in ("released", "fixed")),
            ("alpha", 0 <= self.alpha < 0.5),
            ("frames_per_sample", self.frames_per_sample >= 0),
            ("max_unreadable_fraction", 0 <= self.max_unreadable_fraction <= 1),
            ("num_workers", self.num_workers >= 0),
            ("augment.interpolation", self.augment.interpolation in INTERPOLATIONS),
            ("augment.hflip", 0 <= self.augment.hflip <= 1),
            ("augment.scale", 0 < self.augment.scale[0] <= self.augment.scale[1] <= 1),
            ("augment.ratio", 0 < self.augment.ratio[0] <= self.augment.ratio[1]),
            ("std", all(s > 0 for s in self.std)),
        ]
        if self.interval_range is not None:
            checks.append(("interval_range", 1 <= self.interval_range[0] <= self.interval_range[1]))
        for key, ok in checks:
            if not ok:
                raise ValueError(f"data.{key} has an invalid value {_value(self, key)!r}")


def _value(config: DataConfig, key: str):
    value = config
    for part in key.split("."):
        value = getattr(value, part)
    return value


def build_dataset(cfg: DataConfig, seed: int) -> ClipDataset:
    """Open every source of `cfg` and build the one `ClipDataset`; bad data stops here, with a message."""
    try:
        cfg.validate()
    except ValueError as error:
        raise DataError(str(error)) from None
    sources = [
        open_source(s.kind, s.path, manifest=s.manifest, camera_keys=s.camera_keys, repo_id=s.repo_id,
                    fps=s.fps, verify_files=s.verify_files, cache_dir=cfg.cache_dir)
        for s in cfg.sources
    ]
    return ClipDataset(
        sources,
        num_frames=cfg.num_frames,
        frame_interval=cfg.frame_interval,
        interval_range=cfg.interval_range,
        image_size=cfg.image_size,
        augment=cfg.augment.enabled,
        scale=cfg.augment.scale,
        ratio=cfg.augment.ratio,
        hflip=cfg.augment.hflip,
        interpolation=cfg.augment.interpolation,
        mean=cfg.mean,
        std=cfg.std,
        sampling=cfg.sampling,
        alpha=cfg.alpha,
        frames_per_sample=cfg.frames_per_sample,
        with_actions=cfg.with_actions,
        with_states=cfg.with_states,
        state_dim=cfg.state_dim,
        seed=seed,
        max_unreadable_fraction=cfg.max_unreadable_fraction,
    )


def _worker_init(_: int) -> None:
    """One intra-op thread per worker: workers are processes; threads inside them would oversubscribe."""
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def make_loader(
    dataset: ClipDataset,
    batch_size: int,
    sampler: torch.utils.data.Sampler | None = None,
    num_workers: int = 4,
    drop_last: bool = True,
    prefetch_factor: int = 2,
) -> torch.utils.data.DataLoader:
    """DataLoader over `dataset` in worker processes: persistent workers (call
    `dataset.set_epoch(e)` before each epoch's `iter(loader)`), pinned memory only with CUDA.
    The caller owns `sampler` (distributed sharding and the resume position); None reads in order."""
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        shuffle=False,
        num_workers=num_workers,
        pin_memory=torch.cuda.is_available(),
        drop_last=drop_last,
        persistent_workers=num_workers > 0,
        prefetch_factor=prefetch_factor if num_workers > 0 else None,
        worker_init_fn=_worker_init if num_workers > 0 else None,
    )
