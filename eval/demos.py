"""`stp demos`: expert demonstrations of any suite (or the default pre-training corpus) as LeRobot datasets.

Collection itself is eval/collect.py (workers, seed scheduler, writer), the episode loop
eval/episode.py, the corpus rules eval/corpus.py; the dataset format is in docs/ARCHITECTURE.md.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from typing import ClassVar
from pathlib import Path
from typing import Any

from eval.collect import SUMMARY_FILE, collect_demos, demo_summary
from eval.corpus import build_corpus
from eval.suites.base import RenderConfig, get_suite
from stp.config import Shortcut, add_config_arguments, config_from_args
from stp.data.corpus import default_corpus_root
from stp.data.lerobot import is_dataset


@dataclass
class DemosConfig:
    """What `stp demos` collects (configs/demos/default.yaml + overrides). Unset (None / empty) settings
    come from the suite's protocol configs/suites/{suite}/{profile}.yaml."""

    KEY_ALIASES: ClassVar[dict[str, str]] = {"out": "root"}  # `out` is every command's output key

    suite: str = "metaworld"  # metaworld | dmcontrol | kitchen (or a registered suite)
    tasks: tuple[str, ...] = ()  # default: the suite's evaluation tasks
    root: str = ""  # one dataset per task under it, root/{task}, unless one_dataset (default demos/{suite}; alias: out)
    profile: str = "cpu"  # the protocol giving the unset settings (configs/suites/{suite}/{profile}.yaml)
    episodes: int | None = None  # kept episodes per task (default: the protocol's num_demos)
    base_seed: int | None = None  # episode seeds base_seed, +1, ... (default: the protocol's demo_base_seed)
    cameras: tuple[str, ...] = ()  # cameras to render (default: the protocol's)
    image_size: int | None = None  # frame size in px (default: the protocol's)
    horizon: int | None = None  # steps per episode at most (default: the protocol's)
    shadows: bool | None = None  # None (both): the protocol's render settings; use the same for evaluation
    reflections: bool | None = None  # render reflections (None: the protocol's render settings)
    action_noise: float | None = None  # std of Gaussian noise added to expert actions (None: the protocol's demo_action_noise)
    noise_free_labels: bool | None = None  # label = the expert's action before the noise (DART), the noisy one executed (None: the protocol's)
    stop_after_success: int | None = None  # end an episode this many steps after the first success
    keep_failed: bool = False  # keep unsuccessful episodes too
    video: bool = False  # store frames as lossy AV1 video instead of lossless PNG (docs/evaluation.md)
    one_dataset: bool = False  # all tasks (or the one task) in one dataset at root itself
    workers: int = 1  # worker processes rendering in parallel
    overwrite: bool = False  # replace an existing dataset (else an interrupted collection resumes)
    progress: bool = True  # a progress bar (never when the output is not a terminal)
    corpus: bool = False  # build the default pre-training video corpus instead
    protocol_overrides: tuple[str, ...] = ()  # SuiteProtocol key=value of the profile, e.g. demo_min_fraction=0.9
    replay_from: str = ""  # a DMControl demo dataset to write again at root by replaying its actions (rerender_dataset)

    def validate(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


SHORTCUTS = (
    Shortcut("--suite", "suite", "suite name"),
    Shortcut("--task", "tasks", "task name (default: the suite's evaluation tasks)", "append"),
    Shortcut("--out", "root", "dataset folder: one dataset per task under it (default demos/{suite})", metavar="ROOT"),
    Shortcut("--root", "root", "the older name of --out", metavar="ROOT"),
    Shortcut("--profile", "profile", "protocol giving the defaults (configs/suites/{suite}/{profile}.yaml)"),
    Shortcut("--episodes", "episodes", "kept episodes per task", type=int),
    Shortcut("--base-seed", "base_seed", "first episode seed (default: the protocol's demo_base_seed)", type=int),
    Shortcut("--camera", "cameras", "camera (default: the protocol's)", "append"),
    Shortcut("--image-size", "image_size", "image size", type=int),
    Shortcut("--horizon", "horizon", "steps per episode at most", type=int),
    Shortcut("--keep-failed", "keep_failed", "keep unsuccessful episodes too", "true"),
    Shortcut("--workers", "workers", "worker processes rendering in parallel", type=int),
    Shortcut("--overwrite", "overwrite", "replace an existing dataset", "true"),
    Shortcut("--corpus", "corpus", "build the default pre-training video corpus instead", "true"),
    Shortcut("--no-progress", "progress", "no progress bar (also off when the output is not a terminal)", "false"),
    Shortcut("--set", "protocol_overrides", "protocol override KEY=VALUE (as stp bc's), e.g. --set expert_returns.reacher-hard=200", "append"),
    Shortcut("--replay-from", "replay_from", "re-render this dmcontrol demo dataset at --root by replaying its actions "
             "(its settings, changed by --image-size / --camera / shadows / reflections)"),
)


STP_COMMANDS = {"demos": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """Collect expert demonstrations (or the default video corpus) into LeRobot datasets."""
    add_config_arguments(parser, "demos/default", SHORTCUTS, "action_noise=0.1 stop_after_success=10 shadows=true", cls=DemosConfig)
    parser.set_defaults(func=_main)


def run_demos(cfg: DemosConfig) -> list[dict]:
    """Collect what `cfg` asks for; one summary per dataset written."""
    if cfg.corpus:
        root = default_corpus_root() if not cfg.root else Path(cfg.root)
        if is_dataset(root) and not cfg.overwrite:
            print(f"{root}: the corpus is already built (overwrite=true rebuilds it)")
            return []
        summary = build_corpus(root, workers=cfg.workers, overwrite=cfg.overwrite, progress=cfg.progress)
        print(json.dumps({"root": summary["root"], "episodes": summary["episodes"], "frames": summary["frames"],
                          "seconds": round(summary["collect_seconds"], 1)}))
        return [summary]
    if cfg.replay_from:
        render = None if cfg.shadows is None and cfg.reflections is None else \
            RenderConfig(shadows=bool(cfg.shadows), reflections=bool(cfg.reflections))
        summary = rerender_dataset(cfg.replay_from, cfg.root, cfg.image_size, cfg.cameras or None, render, cfg.workers,
                                   cfg.overwrite)
        print(json.dumps({"root": summary["root"], "episodes": summary["episodes"], "frames": summary["frames"]}))
        return [summary]
    suite = get_suite(cfg.suite)
    protocol = None
    if cfg.protocol_overrides:
        from eval.suites.base import SuiteProtocol
        from stp.config import load_config

        protocol = load_config(SuiteProtocol, suite.protocol_source(cfg.profile), list(cfg.protocol_overrides))
    tasks = list(cfg.tasks) or list(suite.evaluation_tasks)
    base = Path(cfg.root) if cfg.root else Path("demos") / cfg.suite
    suite.check_tasks(tasks)
    # one dataset per task under the root (what `stp bc --demos ROOT` and `--data ROOT/TASK` read), one task included
    groups = [(tasks, base)] if cfg.one_dataset else [([t], base / t) for t in tasks]
    render = None
    if cfg.shadows is not None or cfg.reflections is not None:
        render = RenderConfig(shadows=bool(cfg.shadows), reflections=bool(cfg.reflections))
    summaries = []
    for group, root in groups:
        summary = collect_demos(
            cfg.suite, group, root, num_episodes=cfg.episodes, base_seed=cfg.base_seed,
            cameras=cfg.cameras or None, image_size=cfg.image_size, render=render, action_noise=cfg.action_noise,
            noise_free_labels=cfg.noise_free_labels,
            horizon=cfg.horizon, stop_after_success=cfg.stop_after_success, workers=cfg.workers,
            keep_failed=cfg.keep_failed, profile=cfg.profile, overwrite=cfg.overwrite, video=cfg.video, progress=cfg.progress,
            protocol=protocol,
        )
        rates = ", ".join(f"{t}: {v['expert_success_rate']:.2f} ({v['kept']} kept)" for t, v in summary["tasks"].items())
        print(f"{summary['root']}: {summary['episodes']} episodes, {summary['frames']} frames; expert success {rates}")
        summaries.append(summary)
    return summaries


def rerender_dataset(
    source: str | Path,
    root: str | Path,
    image_size: int | None = None,
    cameras: tuple[str, ...] | None = None,
    render: RenderConfig | None = None,
    workers: int = 1,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write the demos of dataset `source` again at `root` with another image size / camera / render
    settings, by replaying its recorded actions from its episode seeds through eval/collect.py."""
    from eval.suites.dmcontrol import recorded_actions

    source = Path(source).expanduser().resolve()
    summary = demo_summary(source)
    if summary is None:
        raise FileNotFoundError(f"{source}: {SUMMARY_FILE} is missing (not a dataset written by `stp demos`)")
    if summary["suite"] != "dmcontrol":
        raise ValueError(f"{source}: a {summary['suite']!r} dataset, expected a dmcontrol one")
    spec = summary["spec"]
    if spec.get("noise_free_labels"):
        raise ValueError(f"{source}: its actions are noise-free labels, not the executed actions, so replaying them "
                         "does not reproduce its episodes")
    tasks = list(summary["tasks"])
    episodes = recorded_actions(source)
    seeds = [seed for _, seed in episodes]
    num_episodes = max(info["kept"] for info in summary["tasks"].values())
    base_seed = min(seeds)
    keep_failed = any(info["kept"] > round(info["expert_success_rate"] * info["attempted"]) for info in summary["tasks"].values())
    return collect_demos(
        "dmcontrol", tasks, root, num_episodes=num_episodes, base_seed=base_seed,
        cameras=tuple(spec["cameras"]) if cameras is None else tuple(cameras),
        image_size=int(spec["image_size"]) if image_size is None else int(image_size),
        render=(RenderConfig(**spec["render"]) if "render" in spec else RenderConfig(spec["shadows"], spec["reflections"]))
        if render is None else render,
        action_noise=float(spec["action_noise"]), horizon=int(spec["horizon"]),
        stop_after_success=spec["stop_after_success"], workers=workers, keep_failed=keep_failed,
        max_attempts=max(seeds) - base_seed + 1, overwrite=overwrite,
        expert_options={"replay_from": str(Path(source).resolve())},
    )


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    run_demos(config_from_args(DemosConfig, args))
    return 0
