"""What the foreign formats share: load a ViT state-dict file and build the encoder from its shapes;
pool a token sequence the way the user chose ([CLS], mean of the patch tokens, or the model's own
head-less output)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch

from stp.checkpoint import encoder_from_state, read_checkpoint
from stp.errors import CheckpointError

POOLS = ("cls", "mean", "head")  # recorded with the results (Encoder.settings["pool"]); the embedding cache keys on it


def load_vit(path, image_size=None, num_heads=None, mean=None, std=None):
    state, _ = read_checkpoint(path)
    return encoder_from_state(state, None, str(path), Path(path).stem, image_size, num_heads, mean, std)


def check_pool(pool: str, allowed: Sequence[str], source: str, what: str) -> str:
    if pool not in allowed:
        raise CheckpointError(f"{source}: pool={pool!r} is not available for {what}; expected one of {', '.join(allowed)}")
    return pool


def pool_tokens(tokens: torch.Tensor, pool: str, prefix: int) -> torch.Tensor:
    """(B, N, D) tokens -> (B, D): token 0 ([CLS]) or the mean of the tokens after the `prefix`
    class / register tokens."""
    return tokens[:, 0] if pool == "cls" else tokens[:, prefix:].mean(dim=1)

