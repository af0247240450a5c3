"""MaskViT's entries in stp's registries: the `maskvit` encoder checkpoint format and the `maskvit`
objective. stp's registries import this module on their first lookup of an unknown name (a built-in
package's registration.py, stp/registry.py); nothing else imports it."""

from __future__ import annotations

from maskvit.model import MaskViT, ReadoutConfig, encoder_from_checkpoint, is_maskvit_checkpoint
from stp.config import from_dict
from stp.formats import EncoderFormat, register_format
from stp.models import Objective, register_objective


def load(path, readout: ReadoutConfig | dict | None = None, **_vit_options):
    """The trunk's frozen-encoder view; `readout` (a ReadoutConfig or its fields, e.g. `stp bc
    encoder_options={readout: {block: 0, clip: false}}`) picks the read-out. It keeps the tokenizer's
    input size whatever image_size is asked (the record says what it saw)."""
    if isinstance(readout, dict):
        readout = from_dict(ReadoutConfig, readout, "encoder_options.readout")
    return encoder_from_checkpoint(path, readout=readout)


ENCODER_FORMAT = EncoderFormat(
    "maskvit",
    detect=lambda path: path.suffix == ".safetensors" and is_maskvit_checkpoint(path),
    load=load,
    description="a MaskViT checkpoint (tokenizer + trunk; read-out per ReadoutConfig)",
)

OBJECTIVE = Objective("maskvit", MaskViT, vit_named=False)

register_format(ENCODER_FORMAT)
register_objective(OBJECTIVE)
