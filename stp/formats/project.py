"""`project`: the toolkit's own checkpoint folder (stp.checkpoint: model.safetensors + config.json)."""

from __future__ import annotations

from pathlib import Path

from safetensors.torch import safe_open

from stp.checkpoint import encoder_from_state, read_checkpoint
from stp.errors import CheckpointError
from stp.formats import EncoderFormat, register_format


def detect(path: Path) -> bool:
    if path.is_dir():
        return (path / "model.safetensors").is_file()
    if path.suffix != ".safetensors":
        return False
    try:
        with safe_open(str(path), framework="pt") as handle:
            return "stp_config" in (handle.metadata() or {})
    except Exception:
        return False


def load(path, image_size=None, num_heads=None, mean=None, std=None):
    state, config = read_checkpoint(path)
    if config is None:
        raise CheckpointError(f"{path}: not a project checkpoint (no stp_config metadata); name another format as FORMAT:PATH")
    name = f"{config['model_name']}@{config.get('step', 0)}"
    return encoder_from_state(state, config, str(path), name, image_size, num_heads, mean, std)


FORMAT = register_format(EncoderFormat("project", detect, load, "a checkpoint folder of stp pretrain / post-pretrain"))
