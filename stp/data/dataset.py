"""`ClipDataset`: one dataset class for every objective.

A sample is `num_frames` frames of one clip, `frame_interval` frames apart (or an interval
drawn per sample from `interval_range`), cropped and flipped identically, normalised:

    STP      num_frames=2,  frame_interval=16 (4 for post-pre-training), or interval_range=(8, 24)
    MAE      num_frames=1
    MaskViT  num_frames=16, with_actions=True for action conditioning

    {"frames": float32 (T, 3, H, W), "actions": float32 (T, A) (with_actions), "replaced": int64}

Frame positions, for a clip of n frames and interval d:
  * T == 1: a uniformly random frame.
  * T == 2, sampling="released" (the STP release, `datasets_egoclip.py`), with n capped at 10230:
      n > 60:  start ~ U[20, n - 30), future = start + d            (exactly d apart)
      n <= 60: start ~ U[0, 2 + int(alpha n)), future ~ U[int((1 - alpha) n) - 2, n)   (alpha = 0.3;
               the interval is ignored for short clips)
    Where the release could step outside the clip (d > 30, or n < 8 where the two ranges
    overlap or go negative) the positions are clamped into [0, n) and put in time order.
  * otherwise ("fixed", and T > 2): start ~ U[0, n - (T - 1) d], frames start + k d; clips
    shorter than (T - 1) d + 1 are skipped when the dataset is built (counted as "too short").

Determinism: everything random about sample `i` (interval, positions, crop, flip) is drawn from
`np.random.default_rng((seed, epoch, i))`, so a resumed or sharded run sees the same samples.
`set_epoch` writes the epoch to shared memory, so persistent DataLoader workers see it too.
A sample whose frames cannot be read is replaced by another one chosen by
`default_rng((seed, epoch, i, attempt))`, counted, and logged; it never raises mid-run unless
`max_retries` replacements in a row fail.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Sequence

import numpy as np
import torch

from stp.data.sources import Clip, DataError, FrameSource
from stp.data.transforms import IMAGENET_MEAN, IMAGENET_STD, ClipTransform

log = logging.getLogger(__name__)

RELEASED_MAX_LENGTH = 10240 - 10  # the release caps clip lengths here
RELEASED_LONG_CLIP = 60  # clips longer than this use the fixed-interval rule


def released_pair(n: int, interval: int, alpha: float, rng: np.random.Generator) -> list[int]:
    """The released STP current/future frame positions for a clip of `n` frames (see module doc)."""
    n = min(n, RELEASED_MAX_LENGTH)
    if n > RELEASED_LONG_CLIP:
        high = min(n - 30, n - interval)  # the second bound only binds for intervals above 30
        if high > 20:
            start = int(rng.integers(20, high))
            return [start, start + interval]
    start = int(rng.integers(0, 2 + int(alpha * n)))
    end = int(rng.integers(int((1 - alpha) * n) - 2, n))
    start, end = min(max(start, 0), n - 1), min(max(end, 0), n - 1)
    return sorted((start, end))


def _checked(sources: Sequence[FrameSource], num_frames: int, sampling: str, frame_interval: int,
             interval_range: tuple[int, int] | None) -> tuple[int, int] | None:
    """ClipDataset's arguments checked (a DataError naming the bad one); the interval range as ints, or None."""
    if not sources:
        raise DataError("ClipDataset: no sources given")
    if num_frames < 1:
        raise DataError(f"ClipDataset: num_frames must be >= 1, got {num_frames}")
    if sampling not in ("released", "fixed"):
        raise DataError(f"ClipDataset: sampling must be 'released' or 'fixed', got {sampling!r}")
    if interval_range is not None:
        low, high = int(interval_range[0]), int(interval_range[1])
        if not 1 <= low <= high:
            raise DataError(f"ClipDataset: interval_range must be (low, high) with 1 <= low <= high, got {interval_range}")
        return (low, high)
    if frame_interval < 1:
        raise DataError(f"ClipDataset: frame_interval must be >= 1, got {frame_interval}")
    return None


class ClipDataset(torch.utils.data.Dataset):
    def __init__(
        self,
        sources: Sequence[FrameSource],
        num_frames: int = 2,
        frame_interval: int = 16,
        interval_range: tuple[int, int] | None = None,
        image_size: int = 224,
        augment: bool = True,
        scale: tuple[float, float] = (0.8, 1.0),
        ratio: tuple[float, float] = (3 / 4, 4 / 3),
        hflip: float = 0.5,
        interpolation: str = "bicubic",
        mean: tuple[float, float, float] = IMAGENET_MEAN,
        std: tuple[float, float, float] = IMAGENET_STD,
        sampling: str = "released",
        alpha: float = 0.3,
        frames_per_sample: int = 0,
        with_actions: bool = False,
        with_states: bool = False,
        state_dim: int | None = None,
        seed: int = 0,
        max_unreadable_fraction: float = 0.1,
        max_retries: int = 10,
    ):
        self.interval_range = _checked(sources, num_frames, sampling, frame_interval, interval_range)
        self.sources = list(sources)
        self.num_frames = num_frames
        self.frame_interval = frame_interval
        self.sampling = sampling if num_frames == 2 else "fixed"
        self.alpha = alpha
        self.frames_per_sample = frames_per_sample
        self.with_actions = with_actions
        self.with_states = with_states
        self.state_dim = state_dim
        self.seed = seed
        self.max_retries = max_retries
        self.transform = ClipTransform(image_size, augment, tuple(scale), tuple(ratio), hflip, interpolation, tuple(mean), tuple(std))
        self.replaced = 0  # samples replaced in this process (each DataLoader worker counts its own)
        self._epoch = torch.zeros(1, dtype=torch.int64).share_memory_()

        if with_actions:
            lacking = [s.name for s in self.sources if not s.has_actions]
            if lacking:
                raise DataError(f"ClipDataset: with_actions=True but these sources have no actions: {lacking}")
        if with_states:
            lacking = [s.name for s in self.sources if not s.has_states]
            if lacking:
                raise DataError(f"ClipDataset: with_states=True but these sources have no privileged state: {lacking}")

        self._index_clips(max_unreadable_fraction)

    def _padded(self, states: np.ndarray, name: str) -> np.ndarray:
        """States zero-padded to `state_dim` (a suite whose tasks differ in state size trains one head)."""
        if self.state_dim is None or states.shape[-1] == self.state_dim:
            return states
        if states.shape[-1] > self.state_dim:
            raise DataError(f"{name}: privileged state of {states.shape[-1]} dims, more than data.state_dim={self.state_dim}")
        return np.pad(states, [(0, 0)] * (states.ndim - 1) + [(0, self.state_dim - states.shape[-1])])

    def _index_clips(self, max_unreadable_fraction: float) -> None:
        """The clips long enough for this sampling rule (the unreadable-fraction check per source) and the samples
        each gives (`frames_per_sample`), as numpy columns (cheap to fork into loader workers)."""
        frames_per_sample = self.frames_per_sample
        min_length = self.min_clip_length
        self.too_short = 0  # clips skipped for this dataset's sampling rule (the sources' own skips are in source.skipped)
        item_source, item_clip, item_length = [], [], []  # the usable clips, as numpy columns (cheap to fork)
        for s_index, source in enumerate(self.sources):
            lengths = source.clip_lengths()
            usable = np.flatnonzero(lengths >= min_length)
            if len(usable) < len(lengths):
                self.too_short += len(lengths) - len(usable)
                first = int(np.flatnonzero(lengths < min_length)[0])
                log.warning("%s: skipping %d clip(s) shorter than %d frames (e.g. %s, %d frames)", source.name,
                            len(lengths) - len(usable), min_length, source.clips[first].clip_id, lengths[first])
            unreadable = sum(source.skipped.values())
            if source.num_seen and unreadable / source.num_seen > max_unreadable_fraction:
                raise DataError(
                    f"{source.name}: {unreadable} of {source.num_seen} clips cannot be read "
                    f"({dict(source.skipped)}), more than max_unreadable_fraction={max_unreadable_fraction}"
                )
            item_source.append(np.full(len(usable), s_index, dtype=np.int64))
            item_clip.append(usable)
            item_length.append(lengths[usable])
        self._item_source, self._item_clip = np.concatenate(item_source), np.concatenate(item_clip)
        lengths = np.concatenate(item_length)
        if not len(lengths):
            details = "; ".join(f"{s.name}: {len(s.clips)} readable, skipped {dict(s.skipped)}" for s in self.sources)
            raise DataError(f"ClipDataset: no usable clip (need >= {min_length} frames per clip; "
                            f"{self.too_short} too short): {details}")
        counts = np.ones_like(lengths) if frames_per_sample <= 0 else np.maximum(1, lengths // frames_per_sample)
        self._ends = np.cumsum(counts)
        log.info("ClipDataset: %d samples per epoch from %d clips in %d source(s); skipped %s", len(self),
                 len(lengths), len(self.sources), dict(self.skipped))

    @property
    def min_clip_length(self) -> int:
        if self.num_frames == 1:
            return 1
        if self.sampling == "released":
            return 2
        low = self.interval_range[0] if self.interval_range else self.frame_interval
        return (self.num_frames - 1) * low + 1

    @property
    def skipped(self) -> Counter:
        """Clips skipped, by reason, over all sources (unreadable when opened, too short for the sampling rule)."""
        total = Counter()
        for source in self.sources:
            total.update(source.skipped)
        if self.too_short:
            total["too short"] += self.too_short
        return total

    @property
    def epoch(self) -> int:
        return int(self._epoch[0])

    def set_epoch(self, epoch: int) -> None:
        """Call before iterating an epoch's DataLoader (shared with its worker processes)."""
        self._epoch[0] = int(epoch)

    def __len__(self) -> int:
        return int(self._ends[-1])

    @property
    def num_clips(self) -> int:
        return len(self._item_clip)

    def clip_of(self, index: int) -> tuple[FrameSource, Clip]:
        """The source and clip sample `index` is drawn from."""
        k = int(np.searchsorted(self._ends, index, side="right"))
        source = self.sources[int(self._item_source[k])]
        return source, source.clips[int(self._item_clip[k])]

    def sample_indices(self, num_frames_in_clip: int, rng: np.random.Generator) -> list[int]:
        """Frame positions of one sample in a clip of `num_frames_in_clip` frames."""
        n = num_frames_in_clip
        if self.num_frames == 1:
            return [int(rng.integers(0, n))]
        if self.interval_range is None:
            interval = self.frame_interval
        else:
            low, high = self.interval_range
            if self.sampling == "fixed":
                high = min(high, (n - 1) // (self.num_frames - 1))
            interval = int(rng.integers(low, high + 1))
        if self.sampling == "released":
            return released_pair(n, interval, self.alpha, rng)
        start = int(rng.integers(0, n - (self.num_frames - 1) * interval))
        return [start + k * interval for k in range(self.num_frames)]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for ClipDataset of length {len(self)}")
        epoch = self.epoch
        for attempt in range(self.max_retries + 1):
            if attempt == 0:
                rng, i = np.random.default_rng((self.seed, epoch, index)), index
            else:
                rng = np.random.default_rng((self.seed, epoch, index, attempt))
                i = int(rng.integers(0, len(self)))
            source, clip = self.clip_of(i)
            positions = self.sample_indices(clip.num_frames, rng)
            try:
                frames = source.read_frames(clip, positions)
                if len({f.shape for f in frames}) != 1 or frames[0].ndim != 3 or frames[0].shape[2] != 3:
                    raise DataError(f"frames of unequal or non-RGB shapes {[f.shape for f in frames]}")
                actions = source.read_actions(clip, positions) if self.with_actions else None
                states = source.read_states(clip, positions) if self.with_states else None
            except Exception as error:  # noqa: BLE001 - any read failure: replace the sample, count it
                self.replaced += 1
                if self.replaced <= 20 or self.replaced % 100 == 0:
                    log.warning("unreadable sample (%s %s frames %s): %s: %s; replacing it [%d replaced in this process]",
                                source.name, clip.clip_id, positions, type(error).__name__, error, self.replaced)
                continue
            stacked = np.stack(frames)
            box, flip = self.transform.draw(rng, stacked.shape[1], stacked.shape[2])
            sample = {"frames": self.transform(stacked, box, flip), "replaced": torch.tensor(attempt, dtype=torch.int64)}
            if actions is not None:
                sample["actions"] = torch.from_numpy(actions)
            if states is not None:
                sample["states"] = torch.from_numpy(self._padded(states, source.name))
            return sample
        raise DataError(
            f"ClipDataset: sample {index} and {self.max_retries} replacements could not be read "
            f"(is the data still there? see the warnings above)"
        )
