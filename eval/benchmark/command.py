"""`stp benchmark` / `python -m eval.benchmark`: run, estimate, measure the unit costs or write the plan page."""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

from eval.benchmark.config import BenchmarkConfig
from eval.benchmark.costs import estimate, measure_costs, read_costs
from eval.benchmark.page import machine, rereport, write_plan
from eval.benchmark.pipeline import run_benchmark
from stp.io import write_text_atomic


def _main(args: argparse.Namespace) -> int:
    from stp.config import load_config, save_config

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = load_config(BenchmarkConfig, args.config, args.overrides)
    if args.plan:
        write_plan(Path(args.plan))
        print(f"wrote {args.plan}")
        return 0
    if args.rereport:
        rereport(cfg, Path(args.rereport), f"python -m eval.benchmark --config {args.config} --rereport {args.rereport}")
        print(f"rewrote the report sections of {args.rereport}")
        return 0
    if args.measure_costs:
        costs = measure_costs(cfg)
        text = "".join(f"{k}: {v:.6g}\n" for k, v in costs.items())
        print(text, end="")
        if args.measure_costs != "-":
            write_text_atomic(Path(args.measure_costs), f"# measured by `python -m eval.benchmark --config {args.config} --measure-costs {args.measure_costs}` "
                           f"on {time.strftime('%Y-%m-%d %H:%M')} ({machine()}), OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}\n"
                           + text)
        return 0
    if args.estimate:
        rows = estimate(cfg, read_costs(args.costs))
        for stage, seconds in rows:
            print(f"{stage:50s} {seconds / 60:8.1f} min")
        print(f"{'total':50s} {sum(s for _, s in rows) / 60:8.1f} min")
        return 0
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    save_config(cfg, Path(cfg.out) / "config.yaml")
    run_benchmark(cfg)
    return 0


STP_COMMANDS = {"benchmark": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """The CPU benchmark: corpus -> MAE / STP -> post-pre-training -> BC on 15 tasks -> report (resumable)."""
    parser.add_argument("--config", default="benchmark/cpu", help="benchmark config (default configs/benchmark/cpu.yaml)")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="e.g. out=runs/bench2 workers=2")
    parser.add_argument("--estimate", action="store_true", help="print the time estimate per stage instead of running")
    parser.add_argument("--costs", default="benchmark/costs", help="unit costs for --estimate (configs/benchmark/costs.yaml)")
    parser.add_argument("--plan", metavar="PAGE", help="write the page of a benchmark not yet run (how to run, estimates)")
    parser.add_argument("--rereport", metavar="PAGE", help="redo the report sections of a written page (e.g. docs/results-cpu.md) "
                        "from the records next to it, with the current report code")
    parser.add_argument("--measure-costs", metavar="PATH", help="measure the unit costs and write them to PATH ('-': print only)")
    parser.set_defaults(func=_main)
