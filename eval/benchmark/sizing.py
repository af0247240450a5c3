"""Sizing from measured variance: the pilot rows' per-episode std (random init and the state control) -> episodes
per evaluation."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eval.benchmark.config import BenchmarkConfig, suite_protocol
from eval.records import BCRecord, load_records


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


def pooled_std(records: Sequence[BCRecord]) -> tuple[float, int, int, float]:
    """(per-episode std pooled within tasks, tasks, episodes, mean) of the final evaluations of one row."""
    per_task: dict[str, list[float]] = {}
    for record in records:
        if record.final:
            per_task.setdefault(record.task, []).extend(e.value for e in record.episode_results or ())
    variances = [np.var(v, ddof=1) for v in per_task.values() if len(v) > 1]
    values = [x for v in per_task.values() for x in v]
    return (float(np.sqrt(np.mean(variances))) if variances else 0.0, len(per_task), len(values),
            float(np.mean(values)) if values else 0.0)


def size_episodes(cfg: BenchmarkConfig, results: dict[str, Sequence[Path]]) -> dict[str, Any]:
    """Per suite: episodes per evaluation from the largest per-episode std (0-100 points, pooled within tasks) of
    its pilot rows (`results[suite]`: one results file per row, e.g. random init and the state control).

    Pooled within tasks because the report's intervals resample episodes within tasks. The largest std, because
    the rows that matter span the floor and the ceiling: a dead floor (every episode failed) alone would give the
    fewest episodes. No row with variance: the cap."""
    out = {}
    for run in cfg.suites:
        protocol = suite_protocol(cfg, run)
        rows = {}
        for path in results[run.suite]:
            records = load_records(path)
            if records:
                std, tasks_measured, episodes, mean = pooled_std(records)
                rows[str(records[0].encoder.get("name") or Path(path).parent.name)] = {
                    "std": std, "tasks": tasks_measured, "episodes": episodes, "mean": mean}
        std = max((r["std"] for r in rows.values()), default=0.0)
        tasks, seeds = len(run.tasks or protocol.tasks), len(run.seeds or protocol.seeds)
        cap = run.episode_cap(cfg.sizing)
        need = episodes_for(std, tasks, seeds, cfg.sizing.target_half_width) if std > 0 else cap
        chosen = int(min(max(need, cfg.sizing.min_episodes), cap))
        half = Z95 * math.sqrt(2 * std**2 / (tasks * seeds * chosen))
        largest = max(rows, key=lambda n: rows[n]["std"]) if std > 0 else None
        out[run.suite] = {"rows": rows, "std": std, "needed": need, "episodes": chosen, "tasks": tasks, "seeds": seeds,
                          "half_width": half, "target": cfg.sizing.target_half_width,
                          "rule": f"largest pooled within-task std ({largest})" if largest else "no pilot row with variance: the cap"}
    return out
