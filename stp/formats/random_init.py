"""`random`: a seeded random init of a named architecture, `random:ARCH[:IMAGE_SIZE]` (the floor of
every comparison). This is the one parser of `random:` specs."""

from __future__ import annotations

import torch

from stp.encoder import Encoder
from stp.errors import CheckpointError
from stp.formats import EncoderFormat, register_format
from stp.models import create_model, parse_model_name


def random_encoder(arch: str = "vit_tiny_patch16", image_size: int = 112, seed: int = 0) -> Encoder:
    """A randomly initialised encoder of a named architecture (MAE init), the same for every caller."""
    name = arch if arch.startswith(("vit_", "mae_", "stp_")) else f"vit_{arch}"
    try:
        objective = parse_model_name(name)[0]
    except ValueError as error:
        raise CheckpointError(str(error)) from None
    if objective != "vit":
        raise CheckpointError(f"random_encoder takes an encoder name such as vit_tiny_patch16, got {arch!r}")
    generator_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        backbone = create_model(name, img_size=image_size)
    finally:
        torch.random.set_rng_state(generator_state)
    return Encoder(backbone, image_size, name=f"random:{name}", source=f"random:{name}:seed{seed}")


def parse(spec: str, image_size: int | None = None) -> tuple[str, int]:
    """`ARCH[:IMAGE_SIZE]` -> (arch, image size); the spec's size wins over `image_size` (default 224)."""
    arch, _, size = str(spec).partition(":")
    if size and not size.isdigit():
        raise CheckpointError(f"random:{spec}: expected random:ARCH[:IMAGE_SIZE], e.g. random:vit_tiny_patch16:112")
    return arch, int(size) if size else (image_size or 224)


def load(spec, image_size=None, seed=0, **_vit_options) -> Encoder:
    arch, size = parse(spec, image_size)
    return random_encoder(arch, size, seed=seed)


FORMAT = register_format(EncoderFormat("random", lambda path: False, load, "random:ARCH[:IMAGE_SIZE], a seeded random init"))
