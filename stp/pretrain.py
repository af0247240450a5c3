"""`stp pretrain` / `stp post-pretrain`: a model and a dataset from a TrainConfig, then the one loop.

`init_from` starts from any checkpoint `stp.load_encoder` reads: the objective is the checkpoint's
(an MAE checkpoint post-pre-trains as MAE) unless `model.name=...` is given on the command line, the
encoder architecture comes from the checkpoint, the decoders' sizes from the objective's `adapt`
(stp.models), so that a checkpoint's decoders load too (the released STP `.pth`). Without data sources the default corpus is used
(stp/data/corpus.py).
"""

from __future__ import annotations

import argparse
import inspect
import logging
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from stp.checkpoint import CheckpointError, infer_vit_arguments, read_checkpoint, resample_pos_embed
from stp.config import CONFIG_ROOT, ConfigError, Shortcut, add_config_arguments, config_from_args, config_help
from stp.data import SourceConfig, build_dataset
from stp.data.corpus import default_sources
from stp.data.lerobot import is_dataset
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


def requested_objective(args: argparse.Namespace, cfg: TrainConfig) -> str | None:
    """`model.name=...` on the command line picks the objective of an `init_from` run; else None (the checkpoint's)."""
    named = any(o.split("=", 1)[0].strip() in ("model.name", "model") for o in getattr(args, "overrides", []))
    return parse_model_name(cfg.model.name)[0] if named else None


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------
def _common_arguments(parser: argparse.ArgumentParser, default_config: str | None) -> None:
    add_config_arguments(parser, default_config, [
        Shortcut("--out", "run_dir", "run folder", metavar="RUN_DIR"),
        Shortcut("--run-dir", "run_dir", "run folder (the older name of --out)", metavar="RUN_DIR"),
        Shortcut("--no-progress", "progress", "no progress bar (also off when the output is not a terminal)", "false"),
    ], "optim.base_lr=3e-4 max_steps=100", cls=TrainConfig)
    parser.add_argument("--data", action="append", default=[], metavar="PATH",
                        help="data source (repeatable; = data.sources): a video folder, a LeRobot dataset root, "
                             "or MANIFEST.csv@FRAME_ROOT for EgoClip frames")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint in the run folder")
    parser.add_argument("--overwrite", action="store_true",
                        help="delete the run folder's checkpoints, metrics and previews and start over")


def source_from_argument(text: str) -> SourceConfig:
    """`MANIFEST.csv@ROOT` -> EgoClip; a folder with meta/info.json -> LeRobot; else a video folder or file."""
    if "@" in text and text.split("@", 1)[0].endswith(".csv"):
        manifest, root = text.split("@", 1)
        return SourceConfig(kind="egoclip", path=root, manifest=manifest)
    path = Path(text).expanduser()
    if is_dataset(path):
        return SourceConfig(kind="lerobot", path=str(path))
    return SourceConfig(kind="videos", path=str(path))


def _load(args: argparse.Namespace, extra_overrides: list[str]) -> TrainConfig:
    def add_data(cfg: TrainConfig) -> None:
        if args.data:
            cfg.data.sources = [source_from_argument(text) for text in args.data]

    return config_from_args(TrainConfig, args, extra_overrides, adjust=add_data)


def console_logging(cfg: TrainConfig) -> None:
    """Log lines on stderr: warnings under a progress bar, every INFO line (a line per logged step) without one."""
    from stp.progress import interactive

    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    handler.setLevel(logging.WARNING if cfg.progress and interactive() else logging.INFO)
    logging.getLogger().addHandler(handler)
    logging.getLogger().setLevel(logging.INFO)


def train_or_launch(cfg: TrainConfig, resume: bool, objective: str | None, overwrite: bool = False) -> int:
    """Train here, or submit through submitit (`launch.executor`, stp/launch.py): wait for a local job,
    return after submitting a SLURM one. The run folder is checked (and with `overwrite` cleared) first."""
    console_logging(cfg)
    check_run_folder(cfg, resume, overwrite)
    if cfg.launch.executor == "none":
        print(f"checkpoint: {run_training(cfg, resume=resume, objective=objective)}")
        return 0
    from stp.launch import submit

    job = submit(cfg, resume, objective)
    if cfg.launch.executor == "slurm":
        print(f"submitted SLURM job {job.job_id} ({cfg.launch.nodes} x {cfg.launch.gpus_per_node} GPUs); "
              f"logs in {job.paths.folder}, checkpoints in {Path(cfg.run_dir) / 'checkpoints'}")
        return 0
    print(f"checkpoint: {job.results()[0]}")  # every task returns the same folder; rank 0 wrote it
    return 0


def _pretrain(args: argparse.Namespace) -> int:
    cfg = _load(args, [])
    return train_or_launch(cfg, args.resume, requested_objective(args, cfg), args.overwrite)


def _post_pretrain(args: argparse.Namespace) -> int:
    config = args.config or f"post_pretrain/{args.suite}_{args.profile}"
    args.config = config
    cfg = _load(args, [f"init_from={args.init}"])
    if not args.data and not cfg.data.sources:
        raise ConfigError("post-pretrain needs demonstration datasets: --data PATH (LeRobot demos from `stp demos`)")
    return train_or_launch(cfg, args.resume, requested_objective(args, cfg), args.overwrite)


STP_COMMANDS = {"pretrain": "register_pretrain", "post-pretrain": "register_post_pretrain"}  # the `stp` subcommands of this module (stp/registry.py)


def register_pretrain(parser: argparse.ArgumentParser) -> None:
    """Pre-train an encoder (MAE or STP) on videos, frames or LeRobot datasets."""
    _common_arguments(parser, "pretrain/cpu_stp")
    parser.set_defaults(func=_pretrain)


def post_pretrain_suites() -> list[str]:
    """The suites with a post-pre-training recipe: configs/post_pretrain/{suite}_{profile}.yaml."""
    return sorted({p.stem.rsplit("_", 1)[0] for p in (CONFIG_ROOT / "post_pretrain").glob("*_*.yaml")})


def register_post_pretrain(parser: argparse.ArgumentParser) -> None:
    """Continue pre-training a checkpoint on task demonstrations."""
    _common_arguments(parser, None)  # default post_pretrain/{suite}_{profile}
    parser.epilog = config_help(TrainConfig, "post_pretrain/metaworld_cpu")
    parser.add_argument("--init", required=True, metavar="CHECKPOINT",
                        help="checkpoint to start from (any ViT checkpoint load_encoder accepts; a run folder: its latest)")
    parser.add_argument("--suite", default="metaworld", choices=post_pretrain_suites(),
                        help="the recipe configs/post_pretrain/{suite}_{profile}.yaml (default metaworld)")
    parser.add_argument("--profile", default="cpu", choices=["cpu", "gpu"], help="recipe profile (default cpu)")
    parser.set_defaults(func=_post_pretrain)
