"""Model factory with timm-style names: `[mae_|stp_]vit_{tiny,small,base,large,huge}_patch{8,14,16}`.

    create_model("stp_vit_base_patch16")                 # the released STP ViT-B/16 layout
    create_model("mae_vit_tiny_patch16", img_size=112)   # overrides go to the constructor

`vit_*` (timm's name) is the bare encoder, `mae_*` adds the MAE decoder, `stp_*` the spatial and temporal decoders.
Decoders default to the papers' 512 dim / 8 blocks / 16 heads for base and larger encoders, and to
256 / 4 / 8 for tiny and small ones (a toolkit choice: a ViT-B-sized decoder would dominate a tiny
encoder's step time).
"""

from __future__ import annotations

import re
from typing import Any

import torch.nn as nn

from stp.models.mae import MaskedAutoencoderViT
from stp.models.stp import STPViT
from stp.models.vit import VIT_SIZES, VisionTransformer

OBJECTIVES: dict[str, type[nn.Module]] = {"vit": VisionTransformer, "mae": MaskedAutoencoderViT, "stp": STPViT}
_NAME = re.compile(r"^(?:(mae|stp)_)?vit_(tiny|small|base|large|huge)_patch(\d+)$")


def parse_model_name(name: str) -> tuple[str, str, int]:
    match = _NAME.match(name)
    if match is None:
        raise ValueError(
            f"unknown model name {name!r}; expected [mae_|stp_]vit_{{{','.join(VIT_SIZES)}}}_patch{{8,16}}"
        )
    return match.group(1) or "vit", match.group(2), int(match.group(3))


def model_kwargs(name: str, **overrides: Any) -> dict[str, Any]:
    """The full constructor arguments of a named model (what checkpoints record)."""
    objective, size, patch = parse_model_name(name)
    embed_dim, depth, num_heads = VIT_SIZES[size]
    kwargs: dict[str, Any] = dict(img_size=224, patch_size=patch, embed_dim=embed_dim, depth=depth, num_heads=num_heads)
    if objective != "vit":
        small = size in ("tiny", "small")
        kwargs.update(
            decoder_embed_dim=256 if small else 512,
            decoder_depth=4 if small else 8,
            decoder_num_heads=8 if small else 16,
        )
    unknown = set(overrides) - set(_constructor_arguments(OBJECTIVES[objective]))
    if unknown:
        raise ValueError(f"unknown argument(s) {sorted(unknown)} for {name} ({OBJECTIVES[objective].__name__})")
    kwargs.update(overrides)
    return kwargs


def _constructor_arguments(cls: type) -> list[str]:
    import inspect

    return [p for p in inspect.signature(cls.__init__).parameters if p != "self"]


def create_model(name: str, **overrides: Any) -> nn.Module:
    """Build a model by name; `model.model_name` / `model.model_kwargs` record how (for checkpoints)."""
    objective, _, _ = parse_model_name(name)
    kwargs = model_kwargs(name, **overrides)
    model = OBJECTIVES[objective](**kwargs)
    model.model_name = name
    model.model_kwargs = kwargs
    return model


__all__ = ["create_model", "model_kwargs", "parse_model_name", "VisionTransformer", "MaskedAutoencoderViT", "STPViT"]
