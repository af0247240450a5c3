"""Model factory with timm-style names, `[{objective}_]vit_{tiny,small,base,large,huge}_patch{8,14,16}`,
and the registry of training objectives.

    create_model("stp_vit_base_patch16")                 # the released STP ViT-B/16 layout
    create_model("mae_vit_tiny_patch16", img_size=112)   # overrides go to the constructor

`vit_*` (timm's name) is the bare encoder, `mae_*` adds the MAE decoder, `stp_*` the spatial and temporal
decoders. An objective is one registered `Objective` (name, constructor, decoder defaults, checkpoint
adaptation); other packages add theirs on the `stp.objectives` entry point (maskvit/registration.py).
Decoders default to the papers' 512 dim / 8 blocks / 16 heads for base and larger encoders, and to
256 / 4 / 8 for tiny and small ones (a toolkit choice: a ViT-B-sized decoder would dominate a tiny
encoder's step time).
"""

from __future__ import annotations

import inspect
import logging
import re
from dataclasses import dataclass
from typing import Any, Callable

import torch
import torch.nn as nn

from stp.errors import ConfigError
from stp.models.mae import MaskedAutoencoderViT
from stp.models.state import StateRegressionViT
from stp.models.stp import STPViT
from stp.models.vit import VIT_SIZES, VisionTransformer
from stp.registry import Registry

log = logging.getLogger("stp.models")


def _no_decoder(size: str) -> dict[str, Any]:
    return {}


@dataclass(frozen=True)
class Objective:
    """A training objective: how to build its model and how a checkpoint initialises it.

    decoder_defaults(size) -> constructor defaults of the decoder(s) for an encoder size.
    adapt(state, kwargs) -> kwargs: the decoder sizes that let `state`'s decoders load (used by
    `init_from`; the encoder architecture always comes from the checkpoint).
    vit_named: built by `create_model("{name}_vit_{size}_patch{p}")` (False: the objective has its own config).
    """

    name: str
    constructor: Callable[..., nn.Module]
    decoder_defaults: Callable[[str], dict[str, Any]] = _no_decoder
    adapt: Callable[[dict[str, torch.Tensor], dict[str, Any]], dict[str, Any]] | None = None
    vit_named: bool = True


OBJECTIVES = Registry("objective", group="stp.objectives")


def register_objective(objective: Objective) -> Objective:
    return OBJECTIVES.register(objective.name, objective)


def objective_of(model: nn.Module) -> str:
    """The registered name of a model's objective (its class's `objective`, else the registry's entry)."""
    name = getattr(model, "objective", None)
    if name is not None:
        return name
    return next((n for n, o in OBJECTIVES.items() if isinstance(model, o.constructor)), type(model).__name__)


# --------------------------------------------------------------------------------------------
# The built-in objectives: bare ViT, MAE, STP
# --------------------------------------------------------------------------------------------
def paper_decoder(size: str) -> dict[str, Any]:
    small = size in ("tiny", "small")
    return dict(decoder_embed_dim=256 if small else 512, decoder_depth=4 if small else 8, decoder_num_heads=8 if small else 16)


def _decoder_depth(state: dict[str, torch.Tensor], prefix: str) -> int:
    return 1 + max((int(k.split(".")[1]) for k in state if k.startswith(prefix)), default=-1)


def _decoder_width(state: dict[str, torch.Tensor], kwargs: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint's decoder width wins over the config's, so that its decoders load (the released STP: 512 / 16)."""
    kwargs = dict(kwargs)
    decoder_embed = state.get("decoder_embed_2.weight", state.get("decoder_embed.weight"))
    if decoder_embed is None:
        return kwargs
    dim = int(decoder_embed.shape[0])
    if kwargs.get("decoder_embed_dim") not in (None, dim):
        log.info("init_from: decoder width %d from the checkpoint (config said %s)", dim, kwargs["decoder_embed_dim"])
    kwargs["decoder_embed_dim"] = dim
    if dim % kwargs.get("decoder_num_heads", 16):
        kwargs["decoder_num_heads"] = 16 if dim % 16 == 0 else 8
    return kwargs


def adapt_mae(state: dict[str, torch.Tensor], kwargs: dict[str, Any]) -> dict[str, Any]:
    kwargs = _decoder_width(state, kwargs)
    depth = _decoder_depth(state, "decoder_blocks.")
    if depth:
        kwargs["decoder_depth"] = depth
    return kwargs


def adapt_stp(state: dict[str, torch.Tensor], kwargs: dict[str, Any]) -> dict[str, Any]:
    kwargs = _decoder_width(state, kwargs)
    spatial, temporal = _decoder_depth(state, "decoder_blocks_1."), _decoder_depth(state, "decoder_blocks_2.")
    if temporal:
        kwargs["decoder_depth"] = spatial or temporal
        if spatial and temporal != spatial:
            kwargs["temporal_decoder_depth"] = temporal
    return kwargs


register_objective(Objective("vit", VisionTransformer))
register_objective(Objective("mae", MaskedAutoencoderViT, paper_decoder, adapt_mae))
register_objective(Objective("stp", STPViT, paper_decoder, adapt_stp))
register_objective(Objective("state", StateRegressionViT))  # the evaluation's positive control (stp/models/state.py)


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
