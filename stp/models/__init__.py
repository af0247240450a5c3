"""Model factory with timm-style names, `[{objective}_]vit_{tiny,small,base,large,huge}_patch{8,14,16}`,
and the registry of training objectives.

    create_model("stp_vit_base_patch16")                 # the released STP ViT-B/16 layout
    create_model("mae_vit_tiny_patch16", img_size=112)   # overrides go to the constructor

`vit_*` (timm's name) is the bare encoder, `mae_*` adds the MAE decoder, `stp_*` the spatial and temporal
decoders. An objective is one `Objective` (name, constructor, decoder defaults, checkpoint adaptation)
that its own module registers (`OBJECTIVE = register_objective(...)`; the registry, stp/models/objective.py,
finds every module here); other packages add theirs on the `stp.objectives` entry point (maskvit/registration.py).
Decoders default to the papers' 512 dim / 8 blocks / 16 heads for base and larger encoders, and to
256 / 4 / 8 for tiny and small ones (a toolkit choice: a ViT-B-sized decoder would dominate a tiny
encoder's step time).
"""

from __future__ import annotations

import inspect
import re
from typing import Any

import torch.nn as nn

from stp.errors import ConfigError
from stp.models.mae import MaskedAutoencoderViT
from stp.models.objective import OBJECTIVES, Objective, objective_of, register_objective
from stp.models.stp import STPViT
from stp.models.vit import VIT_SIZES, VisionTransformer


# --------------------------------------------------------------------------------------------
# Names -> models
# --------------------------------------------------------------------------------------------
_NAME = re.compile(r"^(?:([a-z0-9]+)_)?vit_([a-z]+)_patch(\d+)$")


def parse_model_name(name: str) -> tuple[str, str, int]:
    """(objective, size, patch) of `[{objective}_]vit_{size}_patch{p}`."""
    match = _NAME.match(name)
    objective = (match.group(1) or "vit") if match else None
    if match is None or match.group(2) not in VIT_SIZES or objective not in OBJECTIVES or not OBJECTIVES.get(objective).vit_named:
        prefixes = "|".join(f"{n}_" for n, o in OBJECTIVES.items() if o.vit_named and n != "vit")
        raise ConfigError(f"unknown model name {name!r}; expected [{prefixes}]vit_{{{','.join(VIT_SIZES)}}}_patch{{8,16}}")
    return objective, match.group(2), int(match.group(3))


def model_kwargs(name: str, **overrides: Any) -> dict[str, Any]:
    """The full constructor arguments of a named model (what checkpoints record)."""
    objective_name, size, patch = parse_model_name(name)
    objective = OBJECTIVES.get(objective_name)
    embed_dim, depth, num_heads = VIT_SIZES[size]
    kwargs: dict[str, Any] = dict(img_size=224, patch_size=patch, embed_dim=embed_dim, depth=depth, num_heads=num_heads)
    kwargs.update(objective.decoder_defaults(size))
    accepted = [p for p in inspect.signature(objective.constructor.__init__).parameters if p != "self"]
    unknown = set(overrides) - set(accepted)
    if unknown:
        raise ConfigError(f"unknown argument(s) {sorted(unknown)} for {name} ({objective.constructor.__name__})")
    kwargs.update(overrides)
    return kwargs


def create_model(name: str, **overrides: Any) -> nn.Module:
    """Build a model by name; `model.model_name` / `model.model_kwargs` record how (for checkpoints)."""
    objective, _, _ = parse_model_name(name)
    kwargs = model_kwargs(name, **overrides)
    model = OBJECTIVES.get(objective).constructor(**kwargs)
    model.model_name = name
    model.model_kwargs = kwargs
    return model


__all__ = [
    "OBJECTIVES", "Objective", "create_model", "model_kwargs", "objective_of", "parse_model_name", "register_objective",
    "VisionTransformer", "MaskedAutoencoderViT", "STPViT",
]
