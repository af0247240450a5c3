"""`stp-pth`: the released STP checkpoint, a torch file {"model": 434 tensors (encoder + both decoders), "args", ...}."""

from __future__ import annotations

from pathlib import Path

from stp.checkpoint import checkpoint_layout
from stp.formats import EncoderFormat, register_format
from stp.formats._foreign import load_vit


def detect(path: Path) -> bool:
    layout = checkpoint_layout(path) if path.suffix != ".safetensors" else None
    return layout is not None and layout[0] == "model" and any(k.startswith("decoder_blocks_2.") for k in layout[1])


FORMAT = register_format(EncoderFormat("stp-pth", detect, load_vit, "the released STP .pth (ViT + spatial / temporal decoders)"))
