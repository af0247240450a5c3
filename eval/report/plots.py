"""The report's PNGs: grouped bars with intervals, paired-difference intervals, performance profiles."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eval.report.runs import SELECTIONS, Comparison, Row
from eval.report.stats import POI_REPS, _seeded
from eval.report.tables import Paired, Table


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> Path:
    from stp.io import atomic_write

    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")
    _pyplot().close(fig)
    return Path(path)


def plot(table: Table, path: str | Path) -> Path:
    """Grouped bars per encoder with 95% intervals as error bars: one panel per suite (its tasks and
    average) and, with several suites, a summary panel (suite averages and WA)."""
    plt = _pyplot()
    panels = []  # (title, group labels, encoder -> cells)
    for suite, tasks in table.suites.items():
        panels.append((suite, [*tasks, "average"], {e: [*(table.task_cells.get((e, suite, t)) for t in tasks),
                                                         table.suite_cells.get((e, suite))] for e in table.encoders}))
    if len(table.suites) > 1:
        panels.append(("all suites", [*table.suites, "WA"], {e: [*(table.suite_cells.get((e, s)) for s in table.suites),
                                                                 table.weighted.get(e)] for e in table.encoders}))
    fig, axes = plt.subplots(1, len(panels), figsize=(max(4.0, 2.2 + 1.1 * sum(len(g) for _, g, _ in panels)), 3.6), squeeze=False)
    width = 0.8 / max(1, len(table.encoders))
    for ax, (title, groups, cells_of) in zip(axes[0], panels):
        for j, encoder in enumerate(table.encoders):
            cells = cells_of[encoder]
            means = [c.mean if c else np.nan for c in cells]
            errors = [[c.mean - c.low if c else 0 for c in cells], [c.high - c.mean if c else 0 for c in cells]]
            x = np.arange(len(groups)) + (j - (len(table.encoders) - 1) / 2) * width
            ax.bar(x, means, width, yerr=errors, capsize=2, label=encoder)
        ax.set_xticks(np.arange(len(groups)), groups, rotation=30, ha="right", fontsize=8)
        ax.set_title(title)
        ax.set_ylabel("success / score (%)")
        ax.set_ylim(0, 105)
    axes[0][-1].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{table.selection} evaluation, mean over episodes and seeds, 95% stratified bootstrap interval", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_paired(comparison: Comparison, baseline: Row, results: list[Paired], selection: str, path: str | Path) -> Path | None:
    """rliable interval plot: per suite and WA, each encoder's difference to the baseline with its 95% interval."""
    from rliable import plot_utils

    shown = [p for p in results if not p.failures and p.weighted is not None]
    if not shown:
        return None
    baseline_label = comparison.labels[baseline]
    metrics_ = [*comparison.suites, "WA"]
    cells = {p.label: [*(p.suites.get(s) for s in comparison.suites), p.weighted] for p in shown}
    points = {k: np.array([c.mean if c else np.nan for c in v]) for k, v in cells.items()}
    intervals = {k: np.array([[c.low if c else np.nan for c in v], [c.high if c else np.nan for c in v]]) for k, v in cells.items()}
    fig, axes = plot_utils.plot_interval_estimates(points, intervals, metric_names=metrics_, algorithms=list(cells),
                                                   row_height=0.6, xlabel_y_coordinate=-0.6 / (0.6 * len(cells)),
                                                   xlabel=f"difference to {baseline_label} ({selection} evaluation), 95% interval")
    for ax in np.atleast_1d(axes):
        ax.axvline(0.0, color="gray", linewidth=0.8, linestyle="--")
    return _save(fig, path)


def plot_profiles(comparison: Comparison, path: str | Path, reps: int = POI_REPS) -> Path | None:
    """rliable performance profiles (fraction of runs with score > tau, 95% intervals), best and last."""
    from rliable import library, plot_utils

    plt = _pyplot()
    tau = np.linspace(0.0, 100.0, 101)
    fig, axes = plt.subplots(1, len(SELECTIONS), figsize=(9, 3.6), squeeze=False)
    drawn = False
    for ax, selection in zip(axes[0], SELECTIONS):
        matrices = {}
        for row in comparison.rows:
            columns = [[seeds[s].score(selection) for s in sorted(seeds)] for (r, _, _), seeds in comparison.cells.items() if r == row]
            if len({len(c) for c in columns}) == 1:  # rliable needs a (runs x tasks) matrix
                matrices[comparison.labels[row]] = np.array(columns, dtype=np.float64).T
        if not matrices:
            continue
        with _seeded():
            profiles, intervals = library.create_performance_profile(
                matrices, tau, custom_profile_func=lambda scores, t: (scores.reshape(-1, 1) > t).mean(axis=0), reps=reps)
        plot_utils.plot_performance_profiles(profiles, tau, performance_profile_cis=intervals, ax=ax,
                                             xlabel=r"score $\tau$ (%)", ylabel=r"fraction of runs with score $> \tau$")
        ax.set_title(f"{selection} evaluation", fontsize=10)
        ax.legend(ax.get_lines()[:len(matrices)], list(matrices), fontsize=7, loc="upper right")
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    fig.tight_layout()
    return _save(fig, path)
