"""MaskViT's entries in stp's registries (declared as entry points in pyproject.toml):
the `maskvit` encoder checkpoint format and the `maskvit` objective."""

from __future__ import annotations

from maskvit.model import MaskViT, encoder_from_checkpoint, is_maskvit_checkpoint
from stp.formats import EncoderFormat
from stp.models import Objective

ENCODER_FORMAT = EncoderFormat(
    "maskvit",
    detect=lambda path: path.suffix == ".safetensors" and is_maskvit_checkpoint(path),
    load=lambda path, **options: encoder_from_checkpoint(path),
    description="a MaskViT checkpoint (tokenizer + trunk, mean-pooled features)",
)

OBJECTIVE = Objective("maskvit", MaskViT, vit_named=False)
