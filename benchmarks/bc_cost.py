"""The CPU profile's cost for one encoder: this checkout against an earlier revision, in one command.

    .venv/bin/python benchmarks/bc_cost.py [--baseline-rev dd162e3] [--suite metaworld] [--out /tmp/bc_cost]

For each of the two code versions (the baseline revision, exported with `git archive`, and this
working tree), in turn on the same machine and with the same venv: `stp demos` for the suite's
protocol tasks, then `stp bc --encoder random:vit_tiny_patch16 --profile cpu` over all of them (the
protocol's tasks x 3 base seeds, an empty cache of its own: STP_CACHE). Printed per version: wall and CPU
seconds (user + sys of the command and the processes it waited for: rollout workers included) of
each stage, the BC evaluations' env steps per second (from results.jsonl) and the success at the
last evaluation, then the baseline / current ratios. The default baseline, dd162e3, is main just
before issue 14's work (one env per worker in rounds, render-v1, encoder in the main process).

Both versions use this venv: a revision whose dependencies are not a subset of today's will not run.
"""

from __future__ import annotations

import argparse
import io
import os
import resource
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
from eval_rates import eval_rate  # benchmarks/ (this script's folder)

from eval.records import load_records

ROOT = Path(__file__).resolve().parents[1]
STP = "import sys; from stp.cli import main; sys.exit(main(sys.argv[1:]))"
ENV = {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}


def export(revision: str, folder: Path) -> Path:
    """The tree of `revision` (git archive) in `folder`."""
    if not (folder / "stp").is_dir():
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision], check=True, capture_output=True).stdout
        folder.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(folder, filter="data")
    return folder


def stp(source: Path, args: list[str], log: Path, cache: Path) -> tuple[float, float]:
    """Run `stp ARGS` from the code in `source` with its cache in `cache` (STP_CACHE, and STP_CACHE_DIR for
    revisions before it); (wall s, CPU s of it and its waited-for children)."""
    env = {**ENV, **os.environ, "PYTHONPATH": str(source),
           "STP_CACHE": str(cache), "STP_CACHE_DIR": str(cache)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with open(log, "a") as out:
        done = subprocess.run([sys.executable, "-c", STP, *args], cwd=source, env=env, stdout=out, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"error: stp {' '.join(args[:1])} from {source} failed (exit {done.returncode}); see {log}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def measure(label: str, source: Path, suite: str, out: Path, workers: int) -> dict[str, float]:
    """Demos, then BC of the random-init floor, from the code in `source`, under out/label."""
    folder = out / label
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "log.txt"
    probe = subprocess.run([sys.executable, "-c", "import stp; print(stp.__file__)"], cwd=source,
                           env={**os.environ, "PYTHONPATH": str(source)}, capture_output=True, text=True, check=True)
    if not probe.stdout.strip().startswith(str(source)):
        sys.exit(f"error: {label}: stp imports from {probe.stdout.strip()}, expected {source}")
    demos_wall, demos_cpu = stp(source, ["demos", "--suite", suite, "--root", str(folder / "demos"), "--workers", str(workers)], log, folder / "cache")
    bc_wall, bc_cpu = stp(source, ["bc", "--encoder", "random:vit_tiny_patch16", "--name", "random-init",
                                   "--demos", str(folder / "demos"), "--suite", suite, "--profile", "cpu",
                                   "--out", str(folder / "bc"), "--workers", str(workers), "--no-progress"],
                               log, folder / "cache")
    records = load_records(folder / "bc" / "results.jsonl")  # either layout: the baseline revision writes the old one
    last_epoch = max(r.epoch for r in records)
    last = np.mean([r.value for r in records if r.epoch == last_epoch])
    eval_seconds = sum(r.eval_time for r in records)
    print(f"{label:>9}: demos {demos_wall:6.0f} s wall ({demos_cpu:6.0f} s CPU); BC {bc_wall:6.0f} s wall "
          f"({bc_cpu:6.0f} s CPU) for {len({(r.task, r.seed) for r in records})} (task, seed) runs, "
          f"{len(records)} evaluations taking {eval_seconds:.0f} s at a median "
          f"{np.median([eval_rate(r) for r in records]):.1f} env steps/s; success at the last evaluation "
          f"{last:.1f}% (mean over runs)", flush=True)
    return {"demos_wall": demos_wall, "bc_wall": bc_wall, "bc_cpu": bc_cpu, "eval_seconds": eval_seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline-rev", default="dd162e3", help="the earlier revision (default: main before issue 14)")
    parser.add_argument("--suite", default="metaworld")
    parser.add_argument("--workers", type=int, default=2, help="rollout / demo workers of both versions")
    parser.add_argument("--out", default="/tmp/bc_cost", help="scratch folder (sources, demos, runs, logs)")
    args = parser.parse_args()
    out = Path(args.out)
    if (out / "current").exists() or (out / "baseline").exists():
        sys.exit(f"error: {out} holds an earlier measurement (current/ or baseline/); give another --out")
    revision = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", args.baseline_rev],
                              check=True, capture_output=True, text=True).stdout.strip()
    head = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"], check=True, capture_output=True,
                          text=True).stdout.strip()
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start; suite {args.suite}, "
          f"profile cpu, random-init ViT-tiny/16, {args.workers} workers; baseline {revision}, current {head}", flush=True)
    baseline = measure("baseline", export(revision, out / "baseline-src"), args.suite, out, args.workers)
    current = measure("current", ROOT, args.suite, out, args.workers)
    print(f"baseline / current: BC wall {baseline['bc_wall'] / current['bc_wall']:.2f}x, BC CPU "
          f"{baseline['bc_cpu'] / current['bc_cpu']:.2f}x, evaluation time {baseline['eval_seconds'] / current['eval_seconds']:.2f}x, "
          f"demos wall {baseline['demos_wall'] / current['demos_wall']:.2f}x; load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
