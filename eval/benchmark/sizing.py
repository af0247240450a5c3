"""Sizing from measured variance: the random-init floor's per-episode std -> episodes per evaluation."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from eval.benchmark.config import BenchmarkConfig, suite_protocol
from eval.records import load_records


Z95 = 1.959964  # two-sided 95% normal quantile


def episodes_for(std: float, tasks: int, seeds: int, half_width: float) -> int:
    """Episodes per evaluation so that the suite average's paired difference has a 95% half-width <= target.

    A paired difference of two encoders on one episode seed has variance <= 2 std^2 (equality with
    uncorrelated outcomes; shared scenes make it smaller), averaged over tasks x seeds x episodes:
    half-width = Z95 * sqrt(2 std^2 / (tasks seeds episodes)).
    """
    if std <= 0:
        return 1
    return math.ceil(2 * (Z95 * std / half_width) ** 2 / (tasks * seeds))


def size_episodes(cfg: BenchmarkConfig, results: dict[str, Path]) -> dict[str, Any]:
    """Per suite: the random-init floor's per-episode std (0-100 scale), pooled within tasks -> episodes per evaluation.

    Pooled within tasks because the report's intervals resample episodes within tasks. A floor without variance
    (every measured episode failed, or all succeeded) says nothing about the encoders above it: the cap is used."""
    out = {}
    for run in cfg.suites:
        protocol = suite_protocol(cfg, run)
        per_task: dict[str, list[float]] = {}
        for record in load_records(results[run.suite]):
            if record.final:
                per_task.setdefault(record.task, []).extend(e.value for e in record.episode_results or ())
        variances = [np.var(v, ddof=1) for v in per_task.values() if len(v) > 1]
        std = float(np.sqrt(np.mean(variances))) if variances else 0.0
        tasks, seeds = len(run.tasks or protocol.tasks), len(run.seeds or protocol.seeds)
        cap = run.episode_cap(cfg.sizing)
        need = episodes_for(std, tasks, seeds, cfg.sizing.target_half_width) if std > 0 else cap
        chosen = int(min(max(need, cfg.sizing.min_episodes), cap))
        half = Z95 * math.sqrt(2 * std**2 / (tasks * seeds * chosen))
        out[run.suite] = {"measured_episodes": sum(len(v) for v in per_task.values()), "measured_tasks": len(per_task),
                          "floor_mean": float(np.mean([x for v in per_task.values() for x in v])) if per_task else 0.0,
                          "std": std, "needed": need, "episodes": chosen, "tasks": tasks, "seeds": seeds,
                          "half_width": half, "target": cfg.sizing.target_half_width,
                          "rule": "pooled within-task std" if std > 0 else "floor without variance: the cap"}
    return out
