"""The tokenizer's pixel range: uint8 frames <-> floats in [-1, 1] (tokenizer, metrics and planning share it)."""

from __future__ import annotations

import torch


def to_model_range(frames: torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, 3) or float [0, 1] (..., 3, H, W) -> float (..., 3, H, W) in [-1, 1]."""
    if frames.dtype == torch.uint8:
        frames = frames.movedim(-1, -3).float() / 255.0
    return frames * 2 - 1


def to_uint8(frames: torch.Tensor) -> torch.Tensor:
    """Float (..., 3, H, W) in [-1, 1] -> uint8 (..., H, W, 3)."""
    return ((frames.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).movedim(-3, -1)
