"""Measure a suite's experts: per task, over N seeds, success rate or return, and seconds per episode.

    stp experts --suite metaworld --episodes 50 --profile gpu --json results/experts_metaworld.json [--workers 2]

Generic over suites (only the Suite interface). With no camera no renderer is made, so the
numbers are the experts' own cost; pass --camera to include rendering.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from eval.collect import CollectionSpec, run_episodes
from eval.suites.base import RenderConfig, get_suite
from stp.config import Shortcut, add_config_arguments, config_from_args
from stp.io import write_text_atomic

log = logging.getLogger("stp.experts")


@dataclass
class ExpertsConfig:
    """What `stp experts` measures (configs/experts/evaluate.yaml + overrides)."""

    KEY_ALIASES: ClassVar[dict[str, str]] = {"out": "json"}  # `out` is every command's output key

    suite: str = "metaworld"  # metaworld | dmcontrol | kitchen (or a registered suite)
    tasks: tuple[str, ...] = ()  # default: the suite's evaluation tasks
    episodes: int = 50  # seeds per task
    base_seed: int = 0  # seeds base_seed, +1, ...
    profile: str = "cpu"  # the protocol giving the horizon and metric
    horizon: int | None = None  # steps per episode at most (default: the protocol's)
    cameras: tuple[str, ...] = ()  # render these cameras too (none: the experts' own cost)
    image_size: int = 112  # render size of `cameras`
    shadows: bool = False  # render shadows
    action_noise: float = 0.0  # std of Gaussian noise added to the expert actions
    expert: str = ""  # the suite's expert option (DMControl: planner | mlp | scripted); "" = the protocol's demo_expert
    workers: int = 1  # episode worker processes (eval.collect.run_episodes)
    json: str = ""  # write the records to this JSON file (alias: out)
    progress: bool = True  # a progress bar (never when the output is not a terminal)

    def validate(self) -> None:
        for key in ("episodes", "workers", "image_size"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")


def evaluate_experts(cfg: ExpertsConfig) -> list[dict[str, Any]]:
    """One record per task: seeds base_seed .. base_seed + episodes - 1, the protocol's horizon and metric.

    Episodes run in the demo collection's worker pool (eval.collect.run_episodes, the one episode loop)."""
    from stp.progress import bar as progress_bar

    suite = get_suite(cfg.suite)
    suite.check_tasks(cfg.tasks)
    protocol = suite.protocol(cfg.profile)
    tasks = list(cfg.tasks or suite.evaluation_tasks)
    horizon = protocol.horizon if cfg.horizon is None else int(cfg.horizon)
    render = RenderConfig(shadows=cfg.shadows)
    expert = cfg.expert or protocol.demo_expert
    spec = CollectionSpec(cfg.suite, tuple(cfg.cameras), int(cfg.image_size), render.resolve(cfg.suite),
                          render.version(cfg.suite), float(cfg.action_noise), horizon, None,
                          expert_options=(("expert", expert),) if expert else ())
    seeds = range(cfg.base_seed, cfg.base_seed + cfg.episodes)
    jobs = iter([(task, seed) for task in tasks for seed in seeds])
    results: dict[tuple[str, int], dict[str, Any]] = {}
    bar = progress_bar(total=len(tasks) * cfg.episodes, desc=f"experts {cfg.suite}", progress=cfg.progress, leave=False)

    def report(info: dict[str, Any]) -> None:
        results[info["task"], info["seed"]] = info
        bar.update(1)

    run_episodes(spec, lambda: next(jobs, None), report, cfg.workers)
    bar.close()
    records = [task_record(cfg, protocol, task, horizon, [results[task, seed] for seed in seeds]) for task in tasks]
    for record in records:
        log.info("%s", json.dumps(record))
    return records


def task_record(cfg: ExpertsConfig, protocol: Any, task: str, horizon: int, infos: list[dict[str, Any]]) -> dict[str, Any]:
    """One task's record from its episodes' infos (eval.episode.rollout_expert), in seed order."""
    returns = np.array([i["return"] for i in infos])
    firsts = [i["first_success"] for i in infos if i["first_success"] is not None]
    return {
        "suite": cfg.suite,
        "task": task,
        "metric": protocol.metric,
        "episodes": cfg.episodes,
        "seeds": [cfg.base_seed, cfg.base_seed + cfg.episodes - 1],
        "horizon": horizon,
        "action_noise": cfg.action_noise,
        "expert": cfg.expert or protocol.demo_expert,
        "cameras": list(cfg.cameras),
        "success_rate": float(np.mean([i["success"] for i in infos])),  # at the last step
        "ever_success_rate": float(np.mean([i["ever_success"] for i in infos])),
        "first_success_mean": float(np.mean(firsts)) if firsts else None,
        "first_success_max": int(max(firsts)) if firsts else None,
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "score_mean": protocol.normalised_score(task, float(returns.mean())),  # the protocol's score (return / 10)
        "seconds_per_episode": float(np.mean([i["seconds"] for i in infos])),
    }


def markdown_table(records: list[dict[str, Any]]) -> str:
    """Success suites: success at the last step and first-success step; score suites: return mean/std."""
    if not records:
        return ""
    if records[0]["metric"] == "success":
        lines = ["| task | success (last step) | ever succeeded | first success: mean / max step | s / episode |",
                 "|---|---|---|---|---|"]
        for r in records:
            first = "-" if r["first_success_mean"] is None else f"{r['first_success_mean']:.0f} / {r['first_success_max']}"
            lines.append(f"| {r['task']} | {r['success_rate']:.2f} | {r['ever_success_rate']:.2f} | {first} | {r['seconds_per_episode']:.3f} |")
    else:
        lines = ["| task | return mean | return std | score (the suite's, of the mean return) | s / episode |", "|---|---|---|---|---|"]
        for r in records:
            lines.append(f"| {r['task']} | {r['return_mean']:.1f} | {r['return_std']:.1f} | {r['score_mean']:.1f} | {r['seconds_per_episode']:.3f} |")
    r = records[0]
    lines.append(f"\n{r['suite']}: {r['episodes']} episodes per task (seeds {r['seeds'][0]}-{r['seeds'][1]}), "
                 f"horizon {r['horizon']}, action noise {r['action_noise']}, cameras {r['cameras'] or 'none'}")
    return "\n".join(lines)


SHORTCUTS = (
    Shortcut("--suite", "suite", "suite name"),
    Shortcut("--task", "tasks", "task (default: the suite's evaluation tasks)", "append"),
    Shortcut("--episodes", "episodes", "seeds per task", type=int),
    Shortcut("--base-seed", "base_seed", "first seed", type=int),
    Shortcut("--profile", "profile", "protocol giving the horizon and metric"),
    Shortcut("--camera", "cameras", "render this camera too", "append"),
    Shortcut("--workers", "workers", "episode worker processes", type=int),
    Shortcut("--out", "json", "write the records to this JSON file", metavar="FILE"),
    Shortcut("--json", "json", "the older name of --out", metavar="FILE"),
    Shortcut("--no-progress", "progress", "no progress bar (also off when the output is not a terminal)", "false"),
)


STP_COMMANDS = {"experts": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """Measure the experts of a suite (success / return, time)."""
    add_config_arguments(parser, "experts/evaluate", SHORTCUTS, "horizon=500 action_noise=0.1 shadows=true", cls=ExpertsConfig)
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    cfg = config_from_args(ExpertsConfig, args)
    records = evaluate_experts(cfg)
    print(markdown_table(records))
    if cfg.json:
        write_text_atomic(cfg.json, json.dumps(records, indent=2))
    return 0
