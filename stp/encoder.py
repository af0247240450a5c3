"""The frozen image encoder every evaluation uses: a backbone plus its preprocessing.

One class for every checkpoint format (stp.formats): ViT encoders of the project, released and
foreign checkpoints, random inits and MaskViT's trunk all come out of `stp.load_encoder` as an Encoder.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from stp.data.transforms import IMAGENET_MEAN, IMAGENET_STD
from stp.precision import DTYPES, autocast


class Encoder(nn.Module):
    """A frozen image encoder with its preprocessing.

    `encoder(images)` maps normalised (B, 3, H, W) floats at `image_size` to (B, D) features
    ([CLS] after the final norm for the project's ViTs; foreign formats pool as `settings["pool"]`
    says). `encoder.preprocess(frames)` turns uint8 (B, H, W, 3) frames (numpy or torch) into such
    inputs: resize (antialiased bilinear; with `crop_pct` < 1, frames of another size are resized
    to image_size / crop_pct and centre-cropped, as timm's and R3M's eval transforms do) and
    mean/std normalisation. `settings` (format, pooling, architecture) enter the fingerprint, so
    the embedding cache keys on them. `objective` is the pre-training objective a project checkpoint's
    config.json names (None for other encoders); it is no part of the fingerprint.
    `precision` ("fp32" unless `set_precision` says otherwise, see stp.precision) is the autocast
    the forward runs under; features are float32 either way, and it is part of the fingerprint.
    """

    def __init__(
        self,
        backbone: nn.Module,
        image_size: int,
        mean: tuple[float, ...] = IMAGENET_MEAN,
        std: tuple[float, ...] = IMAGENET_STD,
        name: str = "encoder",
        source: str = "",
        embed_dim: int | None = None,
        crop_pct: float = 1.0,
        settings: dict | None = None,
        objective: str | None = None,
    ):
        super().__init__()
        self.backbone = backbone
        self.image_size = int(image_size)
        self.mean = tuple(float(m) for m in mean)
        self.std = tuple(float(s) for s in std)
        self.name = name
        self.source = source
        self.embed_dim = int(embed_dim or backbone.embed_dim)
        self.crop_pct = float(crop_pct)
        self.settings = dict(settings or {})
        self.objective = objective
        self.register_buffer("_mean", torch.tensor(self.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("_std", torch.tensor(self.std).view(1, 3, 1, 1), persistent=False)
        self._fingerprint: str | None = None
        self.precision = "fp32"
        self.freeze()

    def freeze(self) -> "Encoder":
        self.requires_grad_(False)
        return self.eval()

    def set_precision(self, precision: str) -> "Encoder":
        """Run the forward at a resolved precision ("fp32", "bf16", "fp16"; see stp.precision.resolve_precision)."""
        if precision not in DTYPES:
            raise ValueError(f"precision must be one of {', '.join(DTYPES)}, got {precision!r}")
        self.precision, self._fingerprint = precision, None
        return self

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        with autocast(self.precision, images.device):
            return self.backbone(images).float()

    def preprocess(self, frames: np.ndarray | torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(np.ascontiguousarray(frames) if isinstance(frames, np.ndarray) else frames)
        if x.ndim == 3:
            x = x.unsqueeze(0)
        if x.ndim != 4 or x.shape[-1] != 3:
            raise ValueError(f"expected uint8 frames (B, H, W, 3), got shape {tuple(x.shape)}")
        x = x.to(self._mean.device).permute(0, 3, 1, 2).float().div_(255.0)
        if tuple(x.shape[-2:]) != (self.image_size, self.image_size):
            size = self.image_size if self.crop_pct >= 1.0 else int(self.image_size / self.crop_pct)
            x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
            if size != self.image_size:
                top = (size - self.image_size) // 2
                x = x[..., top : top + self.image_size, top : top + self.image_size]
        return (x - self._mean) / self._std

    @property
    def fingerprint(self) -> str:
        """A hash of the weights, preprocessing and (unless fp32) precision: the key for embedding caches and runs."""
        if self._fingerprint is None:
            digest = hashlib.sha256()
            identity = [self.image_size, self.mean, self.std, type(self.backbone).__name__]
            if self.crop_pct != 1.0 or self.settings:  # absent for the project's encoders: their caches stay valid
                identity += [self.crop_pct, self.settings]
            if self.precision != "fp32":
                identity.append(self.precision)
            digest.update(json.dumps(identity, sort_keys=True, default=str).encode())
            for name, tensor in sorted(self.backbone.state_dict().items()):
                digest.update(name.encode())
                digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
            self._fingerprint = digest.hexdigest()[:16]
        return self._fingerprint
