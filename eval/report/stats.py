"""The statistics of the report (rliable): stratified bootstrap intervals, IQM, probability of improvement.
Bootstraps use a fixed seed, so a report is reproducible."""

from __future__ import annotations

import contextlib
from typing import Callable, Sequence

import numpy as np


BOOTSTRAP_REPS = 5_000  # intervals of means and paired differences (arch loops in Python: ~0.1-1 ms a resample)


POI_REPS = 1_000  # probability of improvement, IQM and profiles: a costlier function per resample (Mann-Whitney per task)


MIN_IQM_RUNS = 4  # below this the 25% trimmed mean trims nothing or almost everything


@contextlib.contextmanager
def _seeded(seed: int = 0):
    """rliable's bootstraps draw from numpy's global generator: seed it, and restore it afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def estimate_all(columns: Sequence[np.ndarray], statistics: Callable[[list[np.ndarray]], np.ndarray],
                 reps: int = BOOTSTRAP_REPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`statistics(columns)` (a vector) and their 95% percentile intervals from rliable's stratified bootstrap:
    each column (one task's units: episodes, pairs or runs) is resampled with replacement on its own, and
    every statistic is computed on the same resamples."""
    from rliable import library

    columns = [np.asarray(c, dtype=np.float64) for c in columns]
    points = np.atleast_1d(np.asarray(statistics(columns), dtype=np.float64))
    with _seeded():
        if len({len(c) for c in columns}) == 1:  # a (units x tasks) matrix: rliable's StratifiedBootstrap
            _, interval = library.get_interval_estimates(
                {"x": np.stack(columns, axis=1)}, lambda m: np.atleast_1d(statistics(list(m.T))), reps=reps)
        else:  # unequal units per task: StratifiedIndependentBootstrap, one (n, 1) array per task
            _, interval = library.get_interval_estimates(
                {"x": [c[:, None] for c in columns]}, lambda *a: np.atleast_1d(statistics([x[:, 0] for x in a])), reps=reps)
    return points, interval["x"][0], interval["x"][1]


def estimate(columns: Sequence[np.ndarray], statistic: Callable[[list[np.ndarray]], float],
             reps: int = BOOTSTRAP_REPS) -> tuple[float, float, float]:
    """One statistic and its 95% interval (`estimate_all` of one)."""
    points, lows, highs = estimate_all(columns, statistic, reps)
    return float(points[0]), float(lows[0]), float(highs[0])


def iqm(columns: list[np.ndarray]) -> float:
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.concatenate(columns)))


def probability_of_improvement(x: list[np.ndarray], y: list[np.ndarray], reps: int = POI_REPS) -> tuple[float, float, float]:
    """rliable's P(X > Y): per task the Mann-Whitney U over run scores / (n_x n_y), averaged over tasks;
    its 95% interval resamples each encoder's runs per task independently (StratifiedIndependentBootstrap)."""
    from rliable import library, metrics

    def poi(*arrays: np.ndarray) -> np.ndarray:
        half = len(arrays) // 2
        return np.array([np.mean([metrics.probability_of_improvement(a, b) for a, b in zip(arrays[:half], arrays[half:])])])

    arrays = [np.asarray(a, dtype=np.float64)[:, None] for a in (*x, *y)]
    with _seeded():
        point, interval = library.get_interval_estimates({"x": arrays}, poi, reps=reps)
    return float(point["x"][0]), float(interval["x"][0, 0]), float(interval["x"][1, 0])
