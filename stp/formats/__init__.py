"""Encoder checkpoint formats: `stp.load_encoder` turns any of them into a frozen `stp.encoder.Encoder`.

A format is one registered `EncoderFormat` (name, `detect(path) -> bool`, `load(path, **options)
-> Encoder`) in its own file. Built in: `project` (stp checkpoint folders), `stp-pth` (the released
STP .pth), `mae-pth` (MAE .pth), `timm` (bare timm-layout state dicts) and `random` (a seeded
random init, `random:ARCH[:IMAGE_SIZE]`), and the foreign encoders of docs/encoders.md: `timm-model`
(any timm architecture + a weights file), `r3m`, `vc1`, `mvp` and `python` (your own nn.Module,
stp/formats/module.py); a new built-in format is one file here (found by pkgutil), maskvit registers
`maskvit` in maskvit/registration.py and other packages add theirs on the `stp.encoder_formats` entry point. A spec is a path (the format is detected) or
`FORMAT:PATH` (the format is named).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from stp.encoder import Encoder
from stp.errors import CheckpointError
from stp.registry import Registry


@dataclass(frozen=True)
class EncoderFormat:
    name: str
    detect: Callable[[Path], bool]  # cheap where possible; must not raise for files of other formats
    load: Callable[..., Encoder]  # load(path: str | Path, **options) -> Encoder
    description: str = ""
    catch_all: bool = False  # detected only when no other format claims the file (timm: any state dict)


def _format_modules() -> list[str]:
    """Every public module of this package: each registers its format(s) when imported (one file per format)."""
    import pkgutil

    import stp.formats

    return [f"stp.formats.{m.name}" for m in pkgutil.iter_modules(stp.formats.__path__) if not m.name.startswith("_")]


ENCODER_FORMATS = Registry("encoder format", group="stp.encoder_formats", modules=_format_modules)


def register_format(fmt: EncoderFormat) -> EncoderFormat:
    return ENCODER_FORMATS.register(fmt.name, fmt)


def split_spec(spec: str | Path) -> tuple[EncoderFormat | None, str | Path]:
    """`FORMAT:PATH` -> (that format, PATH); anything else -> (None, spec)."""
    if isinstance(spec, str) and ":" in spec:
        name, rest = spec.split(":", 1)
        if name in ENCODER_FORMATS:
            return ENCODER_FORMATS.get(name), rest
    return None, spec


def detect_format(path: str | Path) -> EncoderFormat:
    """The first registered format that recognises `path`, catch-all formats last (a CheckpointError
    naming the problem when none does)."""
    from stp.checkpoint import read_checkpoint

    path = Path(path).expanduser()
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    for fmt in sorted((fmt for _, fmt in ENCODER_FORMATS.items()), key=lambda fmt: fmt.catch_all):
        if fmt.detect(path):
            return fmt
    read_checkpoint(path)  # raises the reading problem (truncated, not a state dict, ...), if that is it
    raise CheckpointError(f"{path}: no encoder format recognises it; known formats: {', '.join(ENCODER_FORMATS.names())} "
                          "(name one as FORMAT:PATH)")


def load_encoder(spec: str | Path, **options: Any) -> Encoder:
    """A frozen encoder in eval mode from `spec`: a checkpoint path (format detected) or `FORMAT:PATH`.

    Options go to the format's `load`; the ViT formats take image_size, num_heads, mean and std (see
    stp.checkpoint.encoder_from_state). Files are never unpickled (safetensors, or torch.load(weights_only=True)).
    """
    from stp.checkpoint import resolve_checkpoint_path

    fmt, path = split_spec(spec)
    if fmt is None or fmt.name == "project":
        path = resolve_checkpoint_path(path)  # a run folder, or RUN_DIR/checkpoints/latest: its newest checkpoint
    if fmt is None:
        fmt = detect_format(path)
    return fmt.load(path, **options)


__all__ = ["ENCODER_FORMATS", "EncoderFormat", "detect_format", "load_encoder", "register_format", "split_spec"]
