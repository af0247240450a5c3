"""Augmentation shared by all frames of a sample: one RandomResizedCrop box and one flip decision,
drawn from the sample's own generator, applied to every frame (STP needs the current and the
future frame aligned), then ImageNet normalisation.

The crop box follows torchvision's `RandomResizedCrop.get_params` (10 tries of a log-uniform
aspect ratio and a uniform area fraction, then a centre-crop fallback), drawn from a numpy
`Generator` so that a sample depends only on (seed, epoch, index). The released STP recipe is
`RandomResizedCrop(224, scale=(0.8, 1.0), interpolation=BICUBIC)` + `RandomHorizontalFlip()`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torchvision.transforms import InterpolationMode
from torchvision.transforms.v2 import functional as F

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
INTERPOLATIONS = {"bicubic": InterpolationMode.BICUBIC, "bilinear": InterpolationMode.BILINEAR}


@dataclass(frozen=True)
class CropBox:
    top: int
    left: int
    height: int
    width: int


def random_resized_crop_box(
    rng: np.random.Generator, height: int, width: int, scale: tuple[float, float], ratio: tuple[float, float]
) -> CropBox:
    """torchvision's RandomResizedCrop.get_params, with a numpy generator."""
    area = height * width
    log_ratio = (math.log(ratio[0]), math.log(ratio[1]))
    for _ in range(10):
        target_area = area * rng.uniform(scale[0], scale[1])
        aspect = math.exp(rng.uniform(log_ratio[0], log_ratio[1]))
        w = int(round(math.sqrt(target_area * aspect)))
        h = int(round(math.sqrt(target_area / aspect)))
        if 0 < w <= width and 0 < h <= height:
            top = int(rng.integers(0, height - h + 1))
            left = int(rng.integers(0, width - w + 1))
            return CropBox(top, left, h, w)
    in_ratio = width / height
    if in_ratio < min(ratio):
        w, h = width, int(round(width / min(ratio)))
    elif in_ratio > max(ratio):
        h, w = height, int(round(height * max(ratio)))
    else:
        w, h = width, height
    return CropBox((height - h) // 2, (width - w) // 2, h, w)


@dataclass(frozen=True)
class ClipTransform:
    """uint8 frames (T, H, W, 3) -> normalised float32 (T, 3, size, size), same crop/flip for all T."""

    image_size: int
    augment: bool = True
    scale: tuple[float, float] = (0.8, 1.0)
    ratio: tuple[float, float] = (3 / 4, 4 / 3)
    hflip: float = 0.5
    interpolation: str = "bicubic"
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD

    def draw(self, rng: np.random.Generator, height: int, width: int) -> tuple[CropBox, bool]:
        """The sample's crop box and flip decision (the full frame and no flip without augmentation)."""
        if not self.augment:
            return CropBox(0, 0, height, width), False
        box = random_resized_crop_box(rng, height, width, self.scale, self.ratio)
        return box, bool(rng.random() < self.hflip)

    def __call__(self, frames: np.ndarray, box: CropBox, flip: bool) -> torch.Tensor:
        x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2)  # (T, 3, H, W) uint8
        x = F.resized_crop(
            x, box.top, box.left, box.height, box.width, [self.image_size, self.image_size],
            interpolation=INTERPOLATIONS[self.interpolation], antialias=True,
        )
        if flip:
            x = x.flip(-1)
        mean = torch.tensor(self.mean).view(1, 3, 1, 1) * 255
        std = torch.tensor(self.std).view(1, 3, 1, 1) * 255
        return (x.float() - mean) / std
