"""Your own `nn.Module` as an encoder: `python:PACKAGE.MODULE:FUNCTION`, or a format of its own.

`FUNCTION(path=None, **options)` returns an `nn.Module` that maps normalised (B, 3, H, W) images to
(B, D) features (or a ready `stp.encoder.Encoder`); its attributes `image_size` (default 224),
`mean` / `std` (default ImageNet) and `embed_dim` (else measured by one forward) give the
preprocessing. The weights file, if any, is the `path=` option:

    stp bc encoder=python:mylab.encoders:build encoder_options.path=/ckpt/mine.pt demos=...

To make it a format that is detected or named like the built-ins (`mine:/ckpt/mine.pt`), wrap the
function with `module_format` and declare it as an entry point in your package:

    # mylab/encoders.py
    FORMAT = module_format("mine", build, detect=lambda path: path.name.startswith("mine"))
    # pyproject.toml
    [project.entry-points."stp.encoder_formats"]
    mine = "mylab.encoders:FORMAT"
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Callable

import torch
import torch.nn as nn

from stp.encoder import IMAGENET_MEAN, IMAGENET_STD, Encoder
from stp.errors import CheckpointError
from stp.formats import EncoderFormat, register_format


def wrap_module(module: nn.Module | Encoder, name: str, source: str, settings: dict[str, Any]) -> Encoder:
    """An Encoder around a user's module (an Encoder is returned as it is)."""
    if isinstance(module, Encoder):
        return module
    if not isinstance(module, nn.Module):
        raise CheckpointError(f"{source}: expected an nn.Module (images -> (B, D) features), got {type(module).__name__}")
    size = int(getattr(module, "image_size", 224))
    embed_dim = getattr(module, "embed_dim", None)
    if embed_dim is None:
        with torch.no_grad():
            out = module.eval()(torch.zeros(1, 3, size, size))
        if out.ndim != 2:
            raise CheckpointError(f"{source}: the module returns shape {tuple(out.shape)} for a (1, 3, {size}, {size}) image; expected (1, D)")
        embed_dim = out.shape[1]
    return Encoder(module, size, tuple(getattr(module, "mean", IMAGENET_MEAN)), tuple(getattr(module, "std", IMAGENET_STD)),
                   name=name, source=source, embed_dim=int(embed_dim), settings=settings)


def module_format(name: str, build: Callable[..., nn.Module], detect: Callable[[Path], bool] = lambda path: False,
                  description: str = "") -> EncoderFormat:
    """An EncoderFormat whose `load(path, **options)` is `build(path, **options)` wrapped as an Encoder."""

    def load(path, **options):
        source = str(Path(path).resolve()) if path else name
        return wrap_module(build(path, **options), name, source, {"format": name, **options})

    return EncoderFormat(name, detect, load, description or f"{build.__module__}.{build.__qualname__}")


def load_python(target: str, path: str | None = None, **options) -> Encoder:
    """`PACKAGE.MODULE:FUNCTION` -> FUNCTION(path, **options) as an Encoder."""
    module_name, _, function = str(target).partition(":")
    if not module_name or not function:
        raise CheckpointError(f"python:{target}: expected python:PACKAGE.MODULE:FUNCTION, e.g. python:mylab.encoders:build")
    try:
        build = getattr(importlib.import_module(module_name), function)
    except (ImportError, AttributeError) as error:
        raise CheckpointError(f"python:{target}: cannot import {function} from {module_name}: {error}") from None
    source = f"python:{target}" + (f"@{Path(path).resolve()}" if path else "")
    return wrap_module(build(path, **options), function, source, {"format": "python", "target": target, "path": path, **options})


FORMAT = register_format(EncoderFormat("python", lambda path: False, load_python, "python:PACKAGE.MODULE:FUNCTION, your own nn.Module"))
