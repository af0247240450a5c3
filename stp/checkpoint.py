"""Checkpoints: the project's own format, foreign checkpoints, and frozen encoders.

Project checkpoint = a folder written atomically (temp folder + rename):
    model.safetensors     all model tensors; its metadata repeats config.json under "stp_config"
    config.json           {"format": "stp-checkpoint", "version": 1, "model_name", "model_kwargs",
                           "objective", "image_size", "mean", "std", "step", ...}
    training_state.pt     optimizer / scheduler / scaler / RNG / data position (training runs only)

`load_encoder(path)` also accepts the released STP `.pth` (a dict with "model"), MAE `.pth`
(encoder only or with decoder), and bare timm-layout state dicts (.pth/.pt/.bin/.safetensors),
inferring the architecture from the tensor shapes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from stp.models import create_model, parse_model_name
from stp.models.vit import HEADS_BY_WIDTH, VisionTransformer, sincos_2d
from stp.precision import DTYPES, autocast

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
FORMAT = "stp-checkpoint"


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not match what was asked for."""


# --------------------------------------------------------------------------------------------
# Writing and reading the project's format
# --------------------------------------------------------------------------------------------
def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    *,
    objective: str,
    step: int = 0,
    image_size: int | None = None,
    mean: tuple[float, ...] = IMAGENET_MEAN,
    std: tuple[float, ...] = IMAGENET_STD,
    extra: dict[str, Any] | None = None,
    training_state: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint folder atomically; an existing folder at `path` is replaced."""
    path = Path(path)
    model_name = getattr(model, "model_name", None)
    kwargs = getattr(model, "model_kwargs", None)
    if model_name is None or kwargs is None:
        raise CheckpointError("save_checkpoint needs a model built by create_model (model_name / model_kwargs)")
    config = {
        "format": FORMAT,
        "version": 1,
        "model_name": model_name,
        "model_kwargs": kwargs,
        "objective": objective,
        "image_size": image_size or _as_int_size(kwargs.get("img_size", 224)),
        "mean": list(mean),
        "std": list(std),
        "step": step,
        **(extra or {}),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        tensors = {name: t.detach().cpu().contiguous() for name, t in model.state_dict().items()}
        save_file(tensors, tmp / "model.safetensors", metadata={"stp_config": json.dumps(config)})
        (tmp / "config.json").write_text(json.dumps(config, indent=2))
        if training_state is not None:
            torch.save(training_state, tmp / "training_state.pt")
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _as_int_size(size: int | list[int] | tuple[int, ...]) -> int:
    return int(size if isinstance(size, int) else size[0])


def read_checkpoint(path: str | Path, weights_only: bool = True) -> tuple[dict[str, torch.Tensor], dict[str, Any] | None]:
    """(state dict, project config or None for foreign files) of any supported checkpoint file/folder."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_dir():
        weights = path / "model.safetensors"
        if not weights.is_file():
            raise CheckpointError(f"{path} is a folder without model.safetensors (not a project checkpoint)")
        path = weights
    if path.suffix == ".safetensors":
        try:
            with safe_open(str(path), framework="pt") as handle:
                metadata = handle.metadata() or {}
            state = load_file(str(path))
        except (SafetensorError, OSError, ValueError) as error:
            raise CheckpointError(f"{path}: cannot read safetensors file (truncated or corrupt?): {error}") from None
        config = json.loads(metadata["stp_config"]) if "stp_config" in metadata else None
        return state, config
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            obj = torch.load(path, map_location="cpu", weights_only=weights_only)
    except Exception as error:  # torch raises several types for truncated zips and pickles
        hint = "" if not weights_only else " If you trust the file, pass weights_only=False."
        raise CheckpointError(f"{path}: cannot read checkpoint (truncated or corrupt file?): {error}.{hint}") from None
    if isinstance(obj, dict):
        for key in ("model", "state_dict", "module"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"{path}: expected a state dict (optionally under 'model'), got {type(obj).__name__}")
    state = {k.removeprefix("module.").removeprefix("_orig_mod."): v for k, v in obj.items()}
    return state, None


def load_model(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """Rebuild the full model (encoder + decoders) of a project checkpoint, e.g. to resume or post-pre-train."""
    state, config = read_checkpoint(path)
    if config is None:
        raise CheckpointError(f"{path} is not a project checkpoint (no stp_config metadata)")
    model = create_model(config["model_name"], **config["model_kwargs"])
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{path}: tensors do not match {config['model_name']}: missing {missing[:5]}, unexpected {unexpected[:5]}")
    return model, config


# --------------------------------------------------------------------------------------------
# Frozen encoders
# --------------------------------------------------------------------------------------------
class Encoder(nn.Module):
    """A frozen image encoder with its preprocessing.

    `encoder(images)` maps normalised (B, 3, H, W) floats at `image_size` to (B, D) features
    ([CLS] after the final norm). `encoder.preprocess(frames)` turns uint8 (B, H, W, 3) frames
    (numpy or torch) into such inputs: resize (antialiased bilinear) and mean/std normalisation.
    `precision` ("fp32" unless `set_precision` says otherwise, see stp.precision) is the autocast
    the forward runs under; features are float32 either way, and it is part of the fingerprint.
    """

    def __init__(
        self,
        backbone: nn.Module,
        image_size: int,
        mean: tuple[float, ...] = IMAGENET_MEAN,
        std: tuple[float, ...] = IMAGENET_STD,
        name: str = "encoder",
        source: str = "",
        embed_dim: int | None = None,
    ):
        super().__init__()
        self.backbone = backbone
        self.image_size = int(image_size)
        self.mean = tuple(float(m) for m in mean)
        self.std = tuple(float(s) for s in std)
        self.name = name
        self.source = source
        self.embed_dim = int(embed_dim or backbone.embed_dim)
        self.register_buffer("_mean", torch.tensor(self.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("_std", torch.tensor(self.std).view(1, 3, 1, 1), persistent=False)
        self._fingerprint: str | None = None
        self.precision = "fp32"  # [speed]
        self.freeze()

    def freeze(self) -> "Encoder":
        self.requires_grad_(False)
        return self.eval()

    def set_precision(self, precision: str) -> "Encoder":  # [speed]
        """Run the forward at a resolved precision ("fp32", "bf16", "fp16"; see stp.precision.resolve_precision)."""
        if precision not in DTYPES:
            raise ValueError(f"precision must be one of {', '.join(DTYPES)}, got {precision!r}")
        self.precision, self._fingerprint = precision, None
        return self

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        with autocast(self.precision, images.device):  # [speed]
            return self.backbone(images).float()

    def preprocess(self, frames: np.ndarray | torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(np.ascontiguousarray(frames) if isinstance(frames, np.ndarray) else frames)
        if x.ndim == 3:
            x = x.unsqueeze(0)
        if x.ndim != 4 or x.shape[-1] != 3:
            raise ValueError(f"expected uint8 frames (B, H, W, 3), got shape {tuple(x.shape)}")
        x = x.to(self._mean.device).permute(0, 3, 1, 2).float().div_(255.0)
        if tuple(x.shape[-2:]) != (self.image_size, self.image_size):
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", antialias=True, align_corners=False)
        return (x - self._mean) / self._std

    @property
    def fingerprint(self) -> str:
        """A hash of the weights, preprocessing and (unless fp32) precision: the key for embedding caches and runs."""
        if self._fingerprint is None:
            digest = hashlib.sha256()
            settings = [self.image_size, self.mean, self.std, type(self.backbone).__name__]
            digest.update(json.dumps(settings + ([self.precision] if self.precision != "fp32" else [])).encode())  # [speed]
            for name, tensor in sorted(self.backbone.state_dict().items()):
                digest.update(name.encode())
                digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
            self._fingerprint = digest.hexdigest()[:16]
        return self._fingerprint


ENCODER_PREFIXES = ("cls_token", "pos_embed", "patch_embed.", "blocks.", "norm.")


def infer_vit_arguments(state: dict[str, torch.Tensor], source: str, num_heads: int | None = None) -> dict[str, Any]:
    """ViT constructor arguments from timm-layout tensor shapes."""
    required = ["patch_embed.proj.weight", "cls_token", "pos_embed", "norm.weight", "blocks.0.attn.qkv.weight"]
    missing = [key for key in required if key not in state]
    if missing:
        hint = ""
        if "fc_norm.weight" in state and "norm.weight" in missing:
            hint = " (it uses global average pooling with fc_norm; only [CLS]-token encoders are supported)"
        sample = ", ".join(list(state)[:5])
        raise CheckpointError(
            f"{source}: not a ViT encoder in the timm/MAE layout: missing {missing}{hint}; its keys start with: {sample}"
        )
    proj = state["patch_embed.proj.weight"]
    embed_dim, in_chans, patch, _ = proj.shape
    depth = 1 + max(int(k.split(".")[1]) for k in state if k.startswith("blocks."))
    num_patches = state["pos_embed"].shape[1] - 1
    grid = int(round(num_patches**0.5))
    if grid * grid != num_patches:
        raise CheckpointError(f"{source}: pos_embed has {num_patches} patches, not a square grid")
    heads = num_heads or HEADS_BY_WIDTH.get(int(embed_dim))
    if heads is None:
        raise CheckpointError(f"{source}: cannot infer the number of heads for width {embed_dim}; pass num_heads=")
    mlp_ratio = state["blocks.0.mlp.fc1.weight"].shape[0] / embed_dim
    return dict(
        img_size=grid * patch, patch_size=int(patch), in_chans=int(in_chans), embed_dim=int(embed_dim),
        depth=depth, num_heads=int(heads), mlp_ratio=float(mlp_ratio),
    )


def resample_pos_embed(pos_embed: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """New-grid position embedding: regenerated when the old one is the fixed sin-cos, else bicubic."""
    dim = pos_embed.shape[-1]
    old = int(round((pos_embed.shape[1] - 1) ** 0.5))
    fixed = torch.from_numpy(sincos_2d(dim, (old, old))).unsqueeze(0)
    if torch.allclose(pos_embed.float(), fixed, atol=1e-4):
        return torch.from_numpy(sincos_2d(dim, grid)).unsqueeze(0)
    cls, patches = pos_embed[:, :1], pos_embed[:, 1:]
    patches = patches.reshape(1, old, old, dim).permute(0, 3, 1, 2)
    patches = F.interpolate(patches.float(), size=grid, mode="bicubic", align_corners=False)
    return torch.cat([cls, patches.permute(0, 2, 3, 1).reshape(1, grid[0] * grid[1], dim)], dim=1)


def load_encoder(
    path: str | Path,
    image_size: int | None = None,
    num_heads: int | None = None,
    mean: tuple[float, ...] | None = None,
    std: tuple[float, ...] | None = None,
    weights_only: bool = True,
) -> Encoder:
    """A frozen encoder in eval mode from any supported checkpoint (see module docstring).

    `image_size` resizes the position embedding (regenerated if it is the fixed sin-cos,
    interpolated otherwise); `num_heads` is needed only for non-standard widths.
    """
    if isinstance(path, str) and path.startswith("random:"):
        return random_encoder(path.removeprefix("random:"), image_size or 224)
    if str(path).endswith(".safetensors"):
        from maskvit.model import encoder_from_checkpoint, is_maskvit_checkpoint

        if is_maskvit_checkpoint(path):  # tokenizer + MaskViT trunk, mean-pooled (maskvit.model)
            return encoder_from_checkpoint(path)
    state, config = read_checkpoint(path, weights_only=weights_only)
    source = str(path)
    arguments = infer_vit_arguments(state, source, num_heads)
    name = Path(path).stem if config is None else f"{config['model_name']}@{config.get('step', 0)}"
    if config is not None:
        mean = mean or tuple(config.get("mean", IMAGENET_MEAN))
        std = std or tuple(config.get("std", IMAGENET_STD))
        if config.get("model_kwargs", {}).get("num_heads"):
            arguments["num_heads"] = int(config["model_kwargs"]["num_heads"])
    encoder_state = {k: v for k, v in state.items() if k.startswith(ENCODER_PREFIXES)}
    if image_size is not None and image_size != arguments["img_size"]:
        if image_size % arguments["patch_size"]:
            raise CheckpointError(f"image_size {image_size} is not divisible by the patch size {arguments['patch_size']}")
        grid = image_size // arguments["patch_size"]
        encoder_state["pos_embed"] = resample_pos_embed(encoder_state["pos_embed"], (grid, grid))
        arguments["img_size"] = image_size
    backbone = VisionTransformer(**arguments)
    missing, unexpected = backbone.load_state_dict(encoder_state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{source}: encoder tensors do not match the inferred ViT {arguments}: missing {missing}, unexpected {unexpected}")
    return Encoder(backbone, arguments["img_size"], mean or IMAGENET_MEAN, std or IMAGENET_STD, name=name, source=source)


def random_encoder(arch: str = "vit_tiny_patch16", image_size: int = 112, seed: int = 0) -> Encoder:
    """A randomly initialised encoder of a named architecture (MAE init), the floor of every comparison."""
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
