"""Measure a suite's experts: per task, over N seeds, success rate or return, and seconds per episode.

    stp experts --suite metaworld --episodes 50 --profile gpu --json results/experts_metaworld.json

Generic over suites (only the Suite interface). With no camera no renderer is made, so the
numbers are the experts' own cost; pass --camera to include rendering.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import eval  # noqa: F401  (headless rendering)
from eval.episode import rollout_expert
from eval.suites.base import RenderConfig, get_suite

log = logging.getLogger("stp.experts")


def evaluate_experts(
    suite_name: str,
    tasks: Sequence[str] | None = None,
    episodes: int = 50,
    base_seed: int = 0,
    horizon: int | None = None,
    profile: str = "cpu",
    cameras: Sequence[str] = (),
    image_size: int = 112,
    render: RenderConfig = RenderConfig(),
    action_noise: float = 0.0,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """One record per task: seeds base_seed .. base_seed + episodes - 1, the protocol's horizon and metric."""
    from tqdm import tqdm

    suite = get_suite(suite_name)
    protocol = suite.protocol(profile)
    tasks = list(suite.evaluation_tasks if tasks is None else tasks)
    horizon = protocol.horizon if horizon is None else int(horizon)
    records = []
    for task in tasks:
        with suite.make_env(task, cameras=tuple(cameras), image_size=image_size, render=render) as env:
            expert = suite.make_expert(env, action_noise=action_noise)
            infos, seconds = [], []
            for seed in tqdm(range(base_seed, base_seed + episodes), desc=task, disable=not progress, leave=False):
                start = time.perf_counter()
                _, info = rollout_expert(env, expert, seed, horizon, record=False)
                seconds.append(time.perf_counter() - start)
                infos.append(info)
        returns = np.array([i["return"] for i in infos])
        firsts = [i["first_success"] for i in infos if i["first_success"] is not None]
        record = {
            "suite": suite_name,
            "task": task,
            "metric": protocol.metric,
            "episodes": episodes,
            "seeds": [base_seed, base_seed + episodes - 1],
            "horizon": horizon,
            "action_noise": action_noise,
            "cameras": list(cameras),
            "success_rate": float(np.mean([i["success"] for i in infos])),  # at the last step
            "ever_success_rate": float(np.mean([i["ever_success"] for i in infos])),
            "first_success_mean": float(np.mean(firsts)) if firsts else None,
            "first_success_max": int(max(firsts)) if firsts else None,
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "score_mean": float(returns.mean() / 10),  # DMControl's score: return / 10
            "seconds_per_episode": float(np.mean(seconds)),
        }
        log.info("%s", json.dumps(record))
        records.append(record)
    return records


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
        lines = ["| task | return mean | return std | score (return / 10) | s / episode |", "|---|---|---|---|---|"]
        for r in records:
            lines.append(f"| {r['task']} | {r['return_mean']:.1f} | {r['return_std']:.1f} | {r['score_mean']:.1f} | {r['seconds_per_episode']:.3f} |")
    r = records[0]
    lines.append(f"\n{r['suite']}: {r['episodes']} episodes per task (seeds {r['seeds'][0]}-{r['seeds'][1]}), "
                 f"horizon {r['horizon']}, action noise {r['action_noise']}, cameras {r['cameras'] or 'none'}")
    return "\n".join(lines)


def register(parser: argparse.ArgumentParser) -> None:
    """Measure the experts of a suite (success / return, time)."""
    parser.add_argument("--suite", default="metaworld")
    parser.add_argument("--task", action="append", default=None, help="task (repeatable); default: the suite's evaluation tasks")
    parser.add_argument("--episodes", type=int, default=50, help="seeds per task")
    parser.add_argument("--base-seed", type=int, default=0)
    parser.add_argument("--profile", default="cpu", help="protocol giving the horizon and metric")
    parser.add_argument("--horizon", type=int, default=None)
    parser.add_argument("--camera", action="append", default=[], help="render this camera too (repeatable)")
    parser.add_argument("--image-size", type=int, default=112)
    parser.add_argument("--shadows", action="store_true")
    parser.add_argument("--action-noise", type=float, default=0.0)
    parser.add_argument("--json", type=Path, default=None, help="write the records here")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    records = evaluate_experts(
        args.suite, args.task, episodes=args.episodes, base_seed=args.base_seed, horizon=args.horizon,
        profile=args.profile, cameras=tuple(args.camera), image_size=args.image_size,
        render=RenderConfig(shadows=args.shadows), action_noise=args.action_noise,
    )
    print(markdown_table(records))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(records, indent=2))
        tmp.replace(args.json)
    return 0
