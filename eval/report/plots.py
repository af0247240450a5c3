"""The report's PNGs: grouped bars with intervals, paired-difference intervals, performance profiles."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eval.report.runs import SELECTIONS, Comparison, Row
from eval.report.stats import POI_REPS, _seeded
from eval.report.tables import Paired, Table, axis_label, pooled_suites, wa_text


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


def _wrap(text: str, width: int = 110) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def plot(table: Table, path: str | Path) -> Path:
    """Grouped bars per encoder with 95% intervals as error bars: one panel per suite (its tasks and
    average) with the suite's own y-axis and unit and, with several suites, a summary panel (suite
    averages and WA); panels wrap at two per row, the legend sits below them."""
    plt = _pyplot()
    panels = []  # (title, group labels, encoder -> cells, y label)
    for suite, tasks in table.suites.items():
        panels.append((suite, [*tasks, "average"], {e: [*(table.task_cells.get((e, suite, t)) for t in tasks),
                                                         table.suite_cells.get((e, suite))] for e in table.encoders},
                       table.axis_labels.get(suite, "success rate (%)")))
    if len(table.pooled) > 1:  # the suites on a 0-100 scale and their WA, on one axis
        units = {table.axis_labels.get(s, "success rate (%)") for s in table.pooled}
        panels.append(("suites on a 0-100 scale", [*table.pooled, "WA"],
                       {e: [*(table.suite_cells.get((e, s)) for s in table.pooled), table.weighted.get(e)] for e in table.encoders},
                       units.pop() if len(units) == 1 else "points (0-100: success % or % of the expert's return)"))
    columns = min(2, len(panels))
    rows = -(-len(panels) // columns)
    width = float(np.clip(max(len(g) for _, g, _, _ in panels) * (0.3 + 0.12 * len(table.encoders)), 4.0, 7.5))
    fig, axes = plt.subplots(rows, columns, figsize=(columns * width, 3.2 * rows + 0.9), squeeze=False)
    bar = 0.8 / max(1, len(table.encoders))
    for ax, (title, groups, cells_of, ylabel) in zip(axes.flat, panels):
        top = 0.0
        for j, encoder in enumerate(table.encoders):
            cells = cells_of[encoder]
            means = [c.mean if c else np.nan for c in cells]
            errors = [[c.mean - c.low if c else 0 for c in cells], [c.high - c.mean if c else 0 for c in cells]]
            top = max([top, *(c.high for c in cells if c)])
            x = np.arange(len(groups)) + (j - (len(table.encoders) - 1) / 2) * bar
            ax.bar(x, means, bar, yerr=errors, capsize=2, label=encoder, color=f"C{j}")
        ax.set_xticks(np.arange(len(groups)), groups, rotation=30, ha="right", fontsize=9)
        ax.set_title(title, fontsize=11)
        ax.set_ylabel(ylabel, fontsize=9)
        ax.set_ylim(0, (min(105.0, top * 1.1) if "%" in ylabel else top * 1.15) or 1.0)
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=9, frameon=False)
    fig.suptitle(f"{table.selection} evaluation: mean over episodes and seeds, 95% stratified bootstrap interval"
                 + (f"\n{_wrap(table.wa_text)}" if len(table.pooled) > 1 else ""), fontsize=10)
    fig.tight_layout(rect=(0, 0.06 + 0.02 * (len(labels) > 6), 1, 1))
    return _save(fig, path)


def plot_paired(comparison: Comparison, baseline: Row, results: list[Paired], selection: str, path: str | Path) -> Path | None:
    """rliable interval plot: per suite and WA, each encoder's difference to the baseline with its 95% interval."""
    from rliable import plot_utils

    shown = [p for p in results if not p.failures and p.weighted is not None]
    if not shown:
        return None
    baseline_label = comparison.labels[baseline]
    with_wa = len(comparison.suites) > 1  # one suite: its panel is the WA already
    metrics_ = [*comparison.suites, *(["WA"] if with_wa else [])]  # each suite in its own unit; WA over the 0-100 suites
    cells = {p.label: [*(p.suites.get(s) for s in comparison.suites), *([p.weighted] if with_wa else [])] for p in shown}
    points = {k: np.array([c.mean if c else np.nan for c in v]) for k, v in cells.items()}
    intervals = {k: np.array([[c.low if c else np.nan for c in v], [c.high if c else np.nan for c in v]]) for k, v in cells.items()}
    xlabel_y = -1.0 / len(cells)  # figure fraction: rliable's x label sits one row height below the axes
    fig, axes = plot_utils.plot_interval_estimates(points, intervals, metric_names=metrics_, algorithms=list(cells),
                                                   row_height=0.6, xlabel_y_coordinate=xlabel_y,
                                                   xlabel=f"difference to {baseline_label} ({selection} evaluation, "
                                                          "in each suite's unit), 95% interval")
    for ax, suite in zip(np.atleast_1d(axes), comparison.suites):
        ax.axvline(0.0, color="gray", linewidth=0.8, linestyle="--")
        ax.set_title(f"{suite}\n({axis_label(comparison.protocols[suite][1])})", fontsize=9)
    if with_wa:
        np.atleast_1d(axes)[-1].axvline(0.0, color="gray", linewidth=0.8, linestyle="--")
        np.atleast_1d(axes)[-1].set_title("WA\n(points, 0-100)", fontsize=9)
        fig.text(0.5, xlabel_y - 0.28 / len(cells), _wrap(wa_text(comparison), 150), ha="center", va="top", fontsize=9)
    return _save(fig, path)


def plot_profiles(comparison: Comparison, path: str | Path, reps: int = POI_REPS) -> Path | None:
    """rliable performance profiles (fraction of runs with score > tau, 95% intervals), best and last, over the
    tasks of the suites on a 0-100 scale (pooled_suites); None when there are none."""
    from rliable import library, plot_utils

    pooled = pooled_suites(comparison)
    if not pooled:
        return None
    plt = _pyplot()
    tau = np.linspace(0.0, 100.0, 101)
    fig, axes = plt.subplots(1, len(SELECTIONS), figsize=(9, 3.6), squeeze=False)
    drawn = False
    for ax, selection in zip(axes[0], SELECTIONS):
        matrices = {}
        for row in comparison.rows:
            columns = [[seeds[s].score(selection) for s in sorted(seeds)]
                       for (r, suite, _), seeds in comparison.cells.items() if r == row and suite in pooled]
            if len({len(c) for c in columns}) == 1:  # rliable needs a (runs x tasks) matrix
                matrices[comparison.labels[row]] = np.array(columns, dtype=np.float64).T
        if not matrices:
            continue
        with _seeded():
            profiles, intervals = library.create_performance_profile(
                matrices, tau, custom_profile_func=lambda scores, t: (scores.reshape(-1, 1) > t).mean(axis=0), reps=reps)
        plot_utils.plot_performance_profiles(profiles, tau, performance_profile_cis=intervals, ax=ax, labelsize=9,
                                             ticklabelsize=8, xlabel=r"score $\tau$ (0-100)",
                                             ylabel=r"fraction of runs with score $> \tau$" if ax is axes[0][0] else "")
        ax.set_title(f"{selection} evaluation", fontsize=10)
        ax.legend(ax.get_lines()[:len(matrices)], list(matrices), fontsize=7, loc="upper right")
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    left = [s for s in comparison.suites if s not in pooled]
    fig.suptitle(f"runs of {', '.join(pooled)}: success % or % of the expert's return"
                 + (f" ({', '.join(left)} left out: not a 0-100 scale)" if left else ""), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)
