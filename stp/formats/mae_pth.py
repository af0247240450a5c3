"""`mae-pth`: facebookresearch/mae checkpoints, a torch file {"model": encoder tensors (+ the decoder), ...}."""

from __future__ import annotations

from pathlib import Path

from stp.checkpoint import checkpoint_layout
from stp.formats import EncoderFormat, register_format
from stp.formats._foreign import load_vit


def detect(path: Path) -> bool:
    layout = checkpoint_layout(path) if path.suffix != ".safetensors" else None
    return layout is not None and layout[0] == "model" and not any(k.startswith("decoder_blocks_2.") for k in layout[1])


FORMAT = register_format(EncoderFormat("mae-pth", detect, load_vit, "an MAE .pth, encoder only or with its decoder"))
