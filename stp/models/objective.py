"""The objective registry: an objective is one `Objective` (name, constructor, decoder defaults,
checkpoint adaptation) that its own module registers, `OBJECTIVE = register_objective(Objective(...))`;
the registry finds the built-in modules of stp/models/ by pkgutil, other packages add theirs on the
`stp.objectives` entry point (maskvit/registration.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import torch
import torch.nn as nn

from stp.registry import Registry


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


def _objective_modules() -> list[str]:
    """Every public module of stp/models/: each registers the objective it defines when imported."""
    import pkgutil

    import stp.models

    return [f"stp.models.{m.name}" for m in pkgutil.iter_modules(stp.models.__path__) if not m.name.startswith("_")]


OBJECTIVES = Registry("objective", group="stp.objectives", modules=_objective_modules)


def register_objective(objective: Objective) -> Objective:
    return OBJECTIVES.register(objective.name, objective)


def objective_of(model: nn.Module) -> str:
    """The registered name of a model's objective (its class's `objective`, else the registry's entry)."""
    name = getattr(model, "objective", None)
    if name is not None:
        return name
    return next((n for n, o in OBJECTIVES.items() if isinstance(model, o.constructor)), type(model).__name__)
