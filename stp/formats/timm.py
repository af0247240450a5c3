"""`timm`: a bare state dict in the timm ViT layout (.pth / .pt / .bin / .safetensors, optionally under
"state_dict" or "module"); the architecture is inferred from the tensor shapes."""

from __future__ import annotations

from pathlib import Path

from stp.checkpoint import checkpoint_layout
from stp.formats import EncoderFormat, register_format
from stp.formats._foreign import load_vit


def detect(path: Path) -> bool:
    layout = checkpoint_layout(path)
    return layout is not None and layout[0] != "model" and bool(layout[1])


FORMAT = register_format(EncoderFormat("timm", detect, load_vit, "a timm-layout ViT state dict", catch_all=True))
