"""What the foreign ViT formats share: load a state-dict file and build the encoder from its shapes."""

from __future__ import annotations

from pathlib import Path

from stp.checkpoint import encoder_from_state, read_checkpoint


def load_vit(path, image_size=None, num_heads=None, mean=None, std=None, weights_only=True):
    state, _ = read_checkpoint(path, weights_only=weights_only)
    return encoder_from_state(state, None, str(path), Path(path).stem, image_size, num_heads, mean, std)
