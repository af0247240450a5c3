"""A model and a dataset from a TrainConfig, then the one loop: what `stp pretrain` / `stp post-pretrain`
(stp/pretrain.py) and a submitted job (stp/launch.py) run.

`init_from` starts from any checkpoint `stp.load_encoder` reads: the objective is the checkpoint's
(an MAE checkpoint post-pre-trains as MAE) unless an objective is asked for, the encoder architecture
comes from the checkpoint, the decoders' sizes from the objective's `adapt` (stp.models), so that a
checkpoint's decoders load too (the released STP `.pth`). Without data sources the default corpus is
used (stp/data/corpus.py).
"""

from __future__ import annotations

import inspect
import logging
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from stp.checkpoint import CheckpointError, infer_vit_arguments, read_checkpoint, resample_pos_embed
from stp.config import ConfigError
from stp.data import build_dataset
from stp.data.corpus import default_sources
from stp.io import writable_folder
from stp.models import OBJECTIVES, create_model, parse_model_name
from stp.models.vit import VIT_SIZES
from stp.train import check_run_folder, train
from stp.train_config import TrainConfig

log = logging.getLogger("stp.train")


def build_model(cfg: TrainConfig) -> nn.Module:
    kwargs = dict(cfg.model.kwargs)
    kwargs.setdefault("img_size", cfg.data.image_size)
    try:
        return create_model(cfg.model.name, **kwargs)
    except (ValueError, TypeError) as error:
        raise ConfigError(f"model: {error}") from None


def checkpoint_objective(state: dict[str, torch.Tensor], config: dict[str, Any] | None) -> str | None:
    """The objective a checkpoint was trained with: recorded in a project checkpoint, else read from its
    decoder tensors (STP: decoder_blocks_2, MAE: decoder_blocks); None for an encoder alone."""
    if config is not None:
        return config.get("objective") or parse_model_name(config["model_name"])[0]
    if any(k.startswith(("decoder_blocks_2.", "decoder_embed_2.")) for k in state):
        return "stp"
    if any(k.startswith("decoder_blocks.") for k in state):
        return "mae"
    return None


def init_model_from(path: str, cfg: TrainConfig, objective: str | None = None) -> tuple[nn.Module, list[str]]:
    """A model initialised from any ViT checkpoint, of `objective`, by default the checkpoint's own
    (an MAE checkpoint stays MAE), else `cfg.model.name`'s (an encoder without decoders).

    Tensors present in the checkpoint with matching shapes are loaded (the released STP `.pth` brings
    its decoders too); the rest stay freshly initialised and are returned (top-level module names of
    the trainable parameters not loaded). The encoder architecture (width, depth, patch) is taken from
    the checkpoint, the decoder sizes from the objective's `adapt`; `cfg.model.kwargs` the objective's
    constructor does not take (an STP config's mask ratios for MAE) are dropped, and logged.
    """
    state, config = read_checkpoint(path)
    configured = parse_model_name(cfg.model.name)[0]
    objective = OBJECTIVES.get(objective or checkpoint_objective(state, config) or configured)
    arguments = infer_vit_arguments(state, path)
    size = next((name for name, (width, _, _) in VIT_SIZES.items() if width == arguments["embed_dim"]), None)
    if size is None:
        raise CheckpointError(f"{path}: encoder width {arguments['embed_dim']} is not a standard ViT width")
    name = f"{objective.name}_vit_{size}_patch{arguments['patch_size']}"
    accepted = set(inspect.signature(objective.constructor.__init__).parameters) - {"self"}
    kwargs = {k: v for k, v in cfg.model.kwargs.items() if k in accepted}
    dropped = sorted(set(cfg.model.kwargs) - accepted)
    if dropped:
        log.info("init_from: %s takes no %s (model.kwargs of the config's %s); not used", name, dropped, cfg.model.name)
    if config is not None and config["model_name"] == name:
        kwargs = {**config["model_kwargs"], **kwargs}
    kwargs.update(depth=arguments["depth"], num_heads=arguments["num_heads"], mlp_ratio=arguments["mlp_ratio"])
    if objective.adapt is not None:
        kwargs = objective.adapt(state, kwargs)
    kwargs["img_size"] = cfg.data.image_size
    model = create_model(name, **kwargs)
    own = model.state_dict()
    if arguments["img_size"] != cfg.data.image_size:
        state = dict(state)
        state["pos_embed"] = resample_pos_embed(state["pos_embed"], model.grid_size)
        state.pop("decoder_pos_embed", None)  # fixed sin-cos: the new model already has it for its grid
    loadable = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(loadable, strict=False)
    fresh = sorted({k.split(".")[0] for k, p in model.named_parameters() if k not in loadable and p.requires_grad})
    return model, fresh


def run_training(cfg: TrainConfig, resume: bool = False, objective: str | None = None, overwrite: bool = False) -> Path:
    """Build (or `init_from`, of `objective`: default the checkpoint's) the model and train it. A run folder
    with checkpoints needs `resume` (continue it) or `overwrite` (start over), checked before anything is built."""
    check_run_folder(cfg, resume, overwrite)
    overwrite = False  # done: the folder has no checkpoints left
    writable_folder(cfg.run_dir, "run folder")
    if not cfg.data.sources:
        cfg.data.sources = default_sources()
    dataset = build_dataset(cfg.data, seed=cfg.seed)
    extra: dict[str, Any] = {}
    torch.manual_seed(cfg.seed)  # the same initial weights in every process and every rerun
    if cfg.init_from:
        model, fresh = init_model_from(cfg.init_from, cfg, objective)
        extra["init_from"] = cfg.init_from
        log.info("initialised %s from %s; freshly initialised: %s", model.model_name, cfg.init_from,
                 ", ".join(fresh) if fresh else "nothing (every trainable tensor came from the checkpoint)")
    else:
        model = build_model(cfg)
    return train(model, dataset, cfg, resume=resume, checkpoint_extra=extra, overwrite=overwrite)
