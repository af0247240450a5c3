"""`stp pretrain` / `stp post-pretrain`: the commands (config, arguments, train here or submit through
stp/launch.py); building the model and running the loop is stp/pretraining.py (`run_training`).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from stp.config import CONFIG_ROOT, ConfigError, Shortcut, add_config_arguments, config_from_args, config_help
from stp.data import SourceConfig
from stp.data.lerobot import is_dataset
from stp.models import parse_model_name
from stp.pretraining import build_model, checkpoint_objective, init_model_from, run_training  # noqa: F401  (re-exported)
from stp.train import check_run_folder
from stp.train_config import TrainConfig

log = logging.getLogger("stp.train")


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


CONSOLE_LOG = "stp-console"  # the name of the root handler console_logging adds


def console_logging(cfg: TrainConfig) -> None:
    """Log lines on stderr: warnings under a progress bar, every INFO line (a line per logged step) without one."""
    from stp.progress import interactive

    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == CONSOLE_LOG]:  # an earlier run's in this process
        root.removeHandler(old)
    handler = logging.StreamHandler()
    handler.set_name(CONSOLE_LOG)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    handler.setLevel(logging.WARNING if cfg.progress and interactive() else logging.INFO)
    root.addHandler(handler)
    root.setLevel(logging.INFO)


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
