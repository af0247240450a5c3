"""`stp demos`: expert demonstrations of any suite (or the default pre-training corpus) as LeRobot datasets.

Collection itself is eval/collect.py (workers, seed scheduler, writer), the episode loop
eval/episode.py, the corpus rules eval/corpus.py; the dataset format is in docs/ARCHITECTURE.md.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from eval.collect import collect_demos
from eval.corpus import build_corpus
from eval.suites.base import RenderConfig, get_suite
from stp.data.corpus import default_corpus_root
from stp.data.lerobot import is_dataset


def register(parser: argparse.ArgumentParser) -> None:
    """Collect expert demonstrations (or the default video corpus) into LeRobot datasets."""
    parser.add_argument("--suite", default="metaworld", help="suite name (metaworld, dmcontrol, kitchen)")
    parser.add_argument("--task", action="append", default=None, help="task name (repeatable); default: the suite's evaluation tasks")
    parser.add_argument("--root", type=Path, default=None, help="dataset folder; with several tasks one dataset per task under it, unless --one-dataset (default ./demos/{suite})")
    parser.add_argument("--profile", default="cpu", help="protocol giving the defaults below (configs/suites/{suite}/{profile}.yaml)")
    parser.add_argument("--episodes", type=int, default=None, help="kept episodes per task (default: the protocol's num_demos)")
    parser.add_argument("--base-seed", type=int, default=0, help="episode seeds are base_seed, base_seed+1, ...")
    parser.add_argument("--camera", action="append", default=None, help="camera (repeatable; default: the protocol's)")
    parser.add_argument("--image-size", type=int, default=None)
    parser.add_argument("--horizon", type=int, default=None)
    parser.add_argument("--shadows", action="store_true", help="render shadows (use the same setting for evaluation)")
    parser.add_argument("--reflections", action="store_true", help="render reflections (same caveat)")
    parser.add_argument("--action-noise", type=float, default=0.0, help="std of Gaussian noise added to expert actions")
    parser.add_argument("--stop-after-success", type=int, default=None, help="end an episode this many steps after first success")
    parser.add_argument("--keep-failed", action="store_true", help="keep unsuccessful episodes too")
    parser.add_argument("--one-dataset", action="store_true", help="all tasks in one dataset at --root")
    parser.add_argument("--workers", type=int, default=1, help="worker processes rendering in parallel")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument("--corpus", action="store_true", help="build the default pre-training video corpus instead")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.corpus:
        root = default_corpus_root() if args.root is None else args.root
        if is_dataset(root) and not args.overwrite:
            print(f"{root}: the corpus is already built (--overwrite rebuilds it)")
            return 0
        summary = build_corpus(args.root, workers=max(1, args.workers), overwrite=args.overwrite)
        print(json.dumps({"root": summary["root"], "episodes": summary["episodes"], "frames": summary["frames"],
                          "seconds": round(summary["collect_seconds"], 1)}))
        return 0
    suite = get_suite(args.suite)
    tasks = args.task or list(suite.evaluation_tasks)
    base = args.root or Path("demos") / args.suite
    groups = [(tasks, base)] if args.one_dataset or args.root and len(tasks) == 1 else [([t], base / t) for t in tasks]
    render = None
    if args.shadows or args.reflections:
        render = RenderConfig(shadows=args.shadows, reflections=args.reflections)
    for group, root in groups:
        summary = collect_demos(
            args.suite, group, root, num_episodes=args.episodes, base_seed=args.base_seed,
            cameras=args.camera, image_size=args.image_size, render=render, action_noise=args.action_noise,
            horizon=args.horizon, stop_after_success=args.stop_after_success, workers=max(1, args.workers),
            keep_failed=args.keep_failed, profile=args.profile, overwrite=args.overwrite,
        )
        rates = ", ".join(f"{t}: {v['expert_success_rate']:.2f} ({v['kept']} kept)" for t, v in summary["tasks"].items())
        print(f"{summary['root']}: {summary['episodes']} episodes, {summary['frames']} frames; expert success {rates}")
    return 0
