"""Checkpoints: the project's own format, reading foreign state dicts, and ViT encoders from tensors.

Project checkpoint = a folder written atomically (temp folder + rename):
    model.safetensors     all model tensors; its metadata repeats config.json under "stp_config"
    config.json           {"format": "stp-checkpoint", "version": 1, "model_name", "model_kwargs",
                           "objective", "image_size", "mean", "std", "step", ...,
                           "sha256": {file: hex digest} of the folder's other files, verified on load}
    training_state.pt     optimizer / scaler / RNG / data position (training runs only): tensors and
                          plain Python values only, read with torch.load(weights_only=True) -- never unpickled

`read_checkpoint` also reads the released STP `.pth` (a dict with "model"), MAE `.pth` (encoder
only or with decoder) and bare timm-layout state dicts (.pth/.pt/.bin/.safetensors);
`encoder_from_state` builds a frozen ViT `Encoder` from any of them, inferring the architecture
from the tensor shapes. `stp.load_encoder` picks the format (stp/formats/).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import pickle
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from stp.encoder import IMAGENET_MEAN, IMAGENET_STD, Encoder
from stp.errors import CheckpointError
from stp.io import open_mode, sha256_file, writable_folder
from stp.models import create_model
from stp.models.vit import HEADS_BY_WIDTH, VisionTransformer, sincos_2d

FORMAT = "stp-checkpoint"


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
    writable_folder(path.parent, "checkpoint folder")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    open_mode(tmp, folder=True)
    try:
        tensors = {name: t.detach().cpu().contiguous() for name, t in model.state_dict().items()}
        save_file(tensors, tmp / "model.safetensors", metadata={"stp_config": json.dumps(config)})
        if training_state is not None:
            torch.save(training_state, tmp / "training_state.pt")
        files = ["model.safetensors"] + (["training_state.pt"] if training_state is not None else [])
        checksums = {name: sha256_file(tmp / name) for name in files}
        (tmp / "config.json").write_text(json.dumps({**config, "sha256": checksums}, indent=2))
        for name in (*files, "config.json"):
            open_mode(tmp / name)
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))  # ours alone
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _load_failure(path: Path, error: Exception) -> str:
    """Why torch.load(weights_only=True) refused a file, in one line."""
    if path.stat().st_size == 0:
        return "the file is empty"
    if isinstance(error, pickle.UnpicklingError) and "weights_only" in str(error).lower():
        return ("it holds Python objects other than tensors and plain values, which are never unpickled (unpickling "
                "runs code); save only the state dict (torch.save(model.state_dict(), path)) or use safetensors")
    return f"truncated or corrupt file? ({str(error).splitlines()[0][:200]})"


def verify_checksum(folder: Path, name: str) -> None:
    """Check `folder/name` against the SHA-256 recorded in `folder/config.json` (project checkpoints since
    the checksums were added; older ones have none and pass)."""
    config_path = folder / "config.json"
    if not config_path.is_file():
        return
    try:
        expected = json.loads(config_path.read_text()).get("sha256", {}).get(name)
    except (json.JSONDecodeError, AttributeError, UnicodeDecodeError):
        raise CheckpointError(f"{config_path}: not a JSON object (a damaged checkpoint)") from None
    if expected is not None and sha256_file(folder / name) != expected:
        raise CheckpointError(f"{folder / name}: checksum mismatch against {config_path} (the file is damaged: "
                              "truncated, bit-flipped or replaced)")


def load_training_state(folder: str | Path) -> dict[str, Any]:
    """The training_state.pt of a checkpoint folder, checked against its checksum and read with
    weights_only=True (tensors and plain values only: a pickle that would run code is refused)."""
    path = Path(folder) / "training_state.pt"
    if not path.is_file():
        raise CheckpointError(f"{path} does not exist")
    verify_checksum(path.parent, path.name)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "weights_only" not in str(error).lower():
            raise CheckpointError(f"{path}: cannot read the training state: {_load_failure(path, error)}") from None
        raise CheckpointError(f"{path}: the training state holds Python objects (code, or the numpy arrays of files from "
                              "older versions), which are never unpickled; start over with --overwrite, or continue "
                              "from the weights with post-pretrain --init") from None
    except Exception as error:  # torch raises several types for truncated zips
        raise CheckpointError(f"{path}: cannot read the training state: {_load_failure(path, error)}") from None
    missing = [k for k in ("optimizer", "scaler", "rng", "step", "epoch", "batch_in_epoch") if not isinstance(state, dict) or k not in state]
    if missing:
        raise CheckpointError(f"{path}: not a training state (missing {missing})")
    return state


def _as_int_size(size: int | list[int] | tuple[int, ...]) -> int:
    return int(size if isinstance(size, int) else size[0])


def resolve_checkpoint_path(path: str | Path) -> Path:
    """A pre-training run folder or `RUN_DIR/checkpoints/latest` -> its newest checkpoint folder
    (`checkpoints/step_*` holding model.safetensors); any other path is returned as it is."""
    path = Path(path).expanduser()
    if path.name == "latest" and path.parent.name == "checkpoints" and not path.exists():
        folder = path.parent
    elif path.is_dir() and not (path / "model.safetensors").exists() and (path / "checkpoints").is_dir():
        folder = path / "checkpoints"
    else:
        return path
    steps = sorted(f for f in folder.glob("step_*") if (f / "model.safetensors").is_file())
    if not steps:
        raise CheckpointError(f"{folder} holds no checkpoint (no step_*/model.safetensors)")
    return steps[-1]


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any] | None]:
    """(state dict, project config or None for foreign files) of any supported checkpoint file/folder
    (a run folder or RUN_DIR/checkpoints/latest: its newest checkpoint).

    .pth / .pt / .bin files are read with torch.load(weights_only=True): tensors and plain values only,
    never unpickled (a pickle that would run code is refused)."""
    path = resolve_checkpoint_path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_dir():
        weights = path / "model.safetensors"
        if not weights.is_file():
            raise CheckpointError(f"{path} is a folder without model.safetensors (not a project checkpoint)")
        path = weights
    if path.name == "model.safetensors":
        verify_checksum(path.parent, path.name)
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
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for truncated zips and pickles
        raise CheckpointError(f"{path}: cannot read checkpoint: {_load_failure(path, error)}") from None
    if isinstance(obj, dict):
        for key in ("model", "state_dict", "module"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"{path}: expected a state dict (optionally under 'model'), got {type(obj).__name__}")
    state = {k.removeprefix("module.").removeprefix("_orig_mod."): v for k, v in obj.items()}
    return state, None


@functools.lru_cache(maxsize=32)
def _layout(path: str, mtime_ns: int, size: int) -> tuple[str | None, frozenset[str]] | None:
    try:
        if path.endswith(".safetensors"):
            with safe_open(path, framework="pt") as handle:
                return None, frozenset(handle.keys())
        with torch.serialization.safe_globals([argparse.Namespace]):
            try:
                obj = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
            except RuntimeError:  # legacy (non-zip) files cannot be memory-mapped
                obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # unreadable: no format claims it, and read_checkpoint names the problem
        return None
    if not isinstance(obj, dict):
        return None
    wrapper = next((key for key in ("model", "state_dict", "module") if isinstance(obj.get(key), dict)), None)
    tensors = obj[wrapper] if wrapper else obj
    return wrapper, frozenset(k.removeprefix("module.").removeprefix("_orig_mod.") for k in tensors)


def checkpoint_layout(path: str | Path) -> tuple[str | None, frozenset[str]] | None:
    """(the dict key the tensors sit under, or None; their names) of a state-dict file, None if unreadable.

    For the formats' `detect`: cached per file version, so detecting several formats reads a file once."""
    path = Path(path)
    if not path.is_file():
        return None
    stat = path.stat()
    return _layout(str(path), stat.st_mtime_ns, stat.st_size)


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
# ViT encoders from state dicts (every ViT checkpoint format uses these)
# --------------------------------------------------------------------------------------------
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


def encoder_from_state(
    state: dict[str, torch.Tensor],
    config: dict[str, Any] | None,
    source: str,
    name: str,
    image_size: int | None = None,
    num_heads: int | None = None,
    mean: tuple[float, ...] | None = None,
    std: tuple[float, ...] | None = None,
) -> Encoder:
    """A frozen ViT encoder from a timm/MAE-layout state dict (decoders and heads are ignored).

    `config` is the project checkpoint's config.json (None for foreign files). `image_size` resizes
    the position embedding (regenerated if it is the fixed sin-cos, interpolated otherwise);
    `num_heads` is needed only for non-standard widths.
    """
    variant = [k for k in state if k.startswith(("reg_token", "norm_pre.")) or ".ls1." in k or ".ls2." in k]
    if variant:  # DINOv2, CLIP, ... in timm names: the project's ViT would silently drop these tensors
        raise CheckpointError(f"{source}: a timm ViT variant (tensors such as {variant[:3]}: register tokens, layer scale or "
                              "pre-norm, which the project's ViT lacks); load it as timm-model:PATH with model=<timm architecture> "
                              "(docs/encoders.md)")
    arguments = infer_vit_arguments(state, source, num_heads)
    if config is not None:
        mean = mean or tuple(config.get("mean", IMAGENET_MEAN))
        std = std or tuple(config.get("std", IMAGENET_STD))
        if config.get("model_kwargs", {}).get("num_heads"):
            arguments["num_heads"] = int(config["model_kwargs"]["num_heads"])
    if image_size is not None and image_size != arguments["img_size"]:
        if image_size % arguments["patch_size"]:
            raise CheckpointError(f"image_size {image_size} is not divisible by the patch size {arguments['patch_size']}")
        arguments["img_size"] = image_size
    backbone = VisionTransformer(**arguments)
    own = backbone.state_dict()
    encoder_state = {k: v for k, v in state.items() if k in own}  # the encoder's tensors, whatever the objective
    if "pos_embed" in encoder_state and encoder_state["pos_embed"].shape != own["pos_embed"].shape:
        encoder_state["pos_embed"] = resample_pos_embed(encoder_state["pos_embed"], backbone.grid_size)
    missing, unexpected = backbone.load_state_dict(encoder_state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{source}: encoder tensors do not match the inferred ViT {arguments}: missing {missing}, unexpected {unexpected}")
    return Encoder(backbone, arguments["img_size"], mean or IMAGENET_MEAN, std or IMAGENET_STD, name=name, source=source,
                   objective=None if config is None else config.get("objective"))
