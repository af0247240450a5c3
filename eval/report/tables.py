"""The report's tables: per task, suite and WA cells with intervals (Table 1), and paired differences to a baseline."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from eval.report.runs import SELECTIONS, Comparison, Row, Run, protocol_difference, single_comparison
from eval.report.stats import BOOTSTRAP_REPS, MIN_IQM_RUNS, POI_REPS, estimate, estimate_all, iqm, probability_of_improvement
from stp.errors import ConfigError


@dataclass
class Cell:
    mean: float
    low: float
    high: float
    seeds: int
    tasks: int
    units: int = 0  # episodes (or seeds, without episode outcomes) per task, the smallest

    def text(self) -> str:
        return f"{self.mean:.1f} [{self.low:.1f}, {self.high:.1f}]"


def task_units(seeds: dict[int, Run], selection: str) -> np.ndarray:
    """A task's resampling units: the selected evaluation's episodes of every seed, or the seed scores
    when some run has no per-episode outcomes."""
    runs = [seeds[s] for s in sorted(seeds)]
    outcomes = [r.outcomes(selection) for r in runs]
    if all(o is not None for o in outcomes):
        return np.array([v for o in outcomes for _, v in sorted(o.items())], dtype=np.float64)
    return np.array([r.score(selection) for r in runs], dtype=np.float64)


@dataclass
class Table:
    """Cells for one selection ("best" or "last") of one comparison."""

    selection: str
    encoders: list[str]  # row labels
    suites: dict[str, list[str]]  # suite -> its tasks (sorted)
    task_cells: dict[tuple[str, str, str], Cell]  # (encoder, suite, task)
    suite_cells: dict[tuple[str, str], Cell]  # (encoder, suite)
    weighted: dict[str, Cell]  # encoder -> weighted average over suites
    iqm: dict[str, Cell] = field(default_factory=dict)  # encoder -> IQM of run scores (>= MIN_IQM_RUNS runs)
    axis_labels: dict[str, str] = field(default_factory=dict)  # suite -> the unit of its cells (axis_label)
    pooled: list[str] = field(default_factory=list)  # the suites WA averages (pooled_suites)
    wa_text: str = ""


def axis_label(protocol: dict) -> str:
    """The unit of a suite's cells: success rate in %, DMControl's score as % of the expert's return or return / 10."""
    if protocol.get("metric", "success") == "success":
        return "success rate (%)"
    return "% of the expert's return" if protocol.get("score") == "expert" else "score: return / 10"


def normalised(protocol: dict) -> bool:
    """Whether a suite's cells are points on a 0-100 scale that may be averaged with other suites': success
    rates, % of the expert's return, or return / 10 over 1000 steps (DMControl's reward is at most 1 a step)."""
    if protocol.get("metric", "success") == "success" or protocol.get("score") == "expert":
        return True
    return protocol.get("horizon") == 1000


def pooled_suites(comparison: Comparison) -> list[str]:
    """The suites the weighted average (WA) pools: those on a normalised 0-100 scale."""
    return [suite for suite in comparison.suites if normalised(comparison.protocols[suite][1])]


def wa_text(comparison: Comparison) -> str:
    """What WA averages, and which suites it leaves out (not on a 0-100 scale)."""
    pooled = pooled_suites(comparison)
    left = [f"{s} ({axis_label(comparison.protocols[s][1])}, {comparison.protocols[s][1].get('horizon')}-step episodes)"
            for s in comparison.suites if s not in pooled]
    text = ("WA: the weighted average, the mean of the task means over the suites on a 0-100 scale (each suite "
            "weighted by its number of tasks, as in the STP paper's Table 1)")
    return text + (f"; it leaves out {', '.join(left)}: not a 0-100 scale" if left else "")


def table_cells(columns: dict[tuple[str, str], np.ndarray], seeds: dict[tuple[str, str], int], reps: int,
                pooled: Sequence[str]) -> tuple[dict[tuple[str, str], Cell], dict[str, Cell], Cell | None]:
    """Per (suite, task) column of units: the task means, suite averages and WA (the mean of the task means of
    the `pooled` suites; None without one), with intervals from one stratified bootstrap, so every cell of a
    row comes from the same resamples."""
    keys = list(columns)
    suites = list(dict.fromkeys(suite for suite, _ in keys))
    members = [[i for i, (s, _) in enumerate(keys) if s == suite] for suite in suites]
    wa = [i for i, (s, _) in enumerate(keys) if s in pooled]

    def statistics(cols: list[np.ndarray]) -> np.ndarray:
        means = np.array([c.mean() for c in cols])
        return np.array([*means, *(means[m].mean() for m in members), *([means[wa].mean()] if wa else [])])

    points, lows, highs = estimate_all([columns[k] for k in keys], statistics, reps)

    def cell(i: int, index: list[int]) -> Cell:
        return Cell(float(points[i]), float(lows[i]), float(highs[i]), seeds=min(seeds[keys[j]] for j in index),
                    tasks=len(index), units=min(len(columns[keys[j]]) for j in index))

    tasks = {key: cell(i, [i]) for i, key in enumerate(keys)}
    per_suite = {suite: cell(len(keys) + n, members[n]) for n, suite in enumerate(suites)}
    return tasks, per_suite, cell(len(points) - 1, wa) if wa else None


def build_table(runs: Sequence[Run] | Comparison, selection: str, reps: int = BOOTSTRAP_REPS) -> Table:
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    comparison = single_comparison(runs)
    labels = comparison.labels
    table = Table(selection, [labels[r] for r in comparison.rows], comparison.suites, {}, {}, {},
                  axis_labels={suite: axis_label(protocol) for suite, (_, protocol) in comparison.protocols.items()},
                  pooled=pooled_suites(comparison), wa_text=wa_text(comparison))
    for row in comparison.rows:
        label = labels[row]
        columns, seeds_of, scores = {}, {}, []
        for suite, tasks in comparison.suites.items():
            for task in tasks:
                seeds = comparison.cells.get((row, suite, task))
                if seeds:
                    columns[(suite, task)] = task_units(seeds, selection)
                    seeds_of[(suite, task)] = len(seeds)
                    if suite in table.pooled:  # the IQM pools run scores on one 0-100 scale, as WA does
                        scores.append(np.array([seeds[s].score(selection) for s in sorted(seeds)]))
        if not columns:
            continue
        tasks, suites, weighted = table_cells(columns, seeds_of, reps, table.pooled)
        table.task_cells.update({(label, suite, task): c for (suite, task), c in tasks.items()})
        table.suite_cells.update({(label, suite): c for suite, c in suites.items()})
        if weighted is not None:
            table.weighted[label] = weighted
        if sum(len(s) for s in scores) >= MIN_IQM_RUNS:
            table.iqm[label] = Cell(*estimate(scores, iqm, min(reps, POI_REPS)), seeds=min(len(s) for s in scores), tasks=len(scores),
                                    units=sum(len(s) for s in scores))
    return table


def _cell_text(c: Cell | None, expected_tasks: int) -> str:
    if c is None:
        return "-"
    return c.text() + (f" ({c.tasks}/{expected_tasks} tasks)" if c.tasks < expected_tasks else "")


TITLES = {"best": "best evaluation (max over evaluations: optimistically biased)", "last": "last evaluation"}


def markdown(table: Table) -> str:
    """The summary table (suites + weighted average, Table 1), the IQM, and one per-task table per suite."""
    title = TITLES[table.selection]
    lines = [f"### Summary, {title}", ""]
    suites = list(table.suites)
    total_tasks = sum(len(table.suites[s]) for s in table.pooled)
    lines.append("| encoder | " + " | ".join(suites) + " | WA |")
    lines.append("|---" * (len(suites) + 2) + "|")
    for encoder in table.encoders:
        row = [_cell_text(table.suite_cells.get((encoder, s)), len(table.suites[s])) for s in suites]
        row.append(_cell_text(table.weighted.get(encoder), total_tasks))
        lines.append(f"| {encoder} | " + " | ".join(row) + " |")
    units = "; ".join(f"{suite}: {table.axis_labels[suite]}" for suite in suites if suite in table.axis_labels)
    lines += ["", table.wa_text + "." + (f" Units: {units}." if units else "")]
    if table.iqm:
        lines += ["", "| encoder | IQM of run scores | runs |", "|---|---|---|"]
        lines += [f"| {e} | {table.iqm[e].text()} | {table.iqm[e].units} |" for e in table.encoders if e in table.iqm]
    for suite, tasks in table.suites.items():
        lines += ["", f"#### {suite}, {title}", ""]
        lines.append("| encoder | " + " | ".join(tasks) + " | average | seeds x units |")
        lines.append("|---" * (len(tasks) + 3) + "|")
        for encoder in table.encoders:
            row = [_cell_text(table.task_cells.get((encoder, suite, t)), 1) for t in tasks]
            row.append(_cell_text(table.suite_cells.get((encoder, suite)), len(tasks)))
            shapes = sorted({(c.seeds, c.units // max(1, c.seeds)) for t in tasks if (c := table.task_cells.get((encoder, suite, t)))})
            row.append("/".join(f"{s}x{u}" for s, u in shapes) or "-")
            lines.append(f"| {encoder} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def find_baseline(comparisons_: Sequence[Comparison], name: str) -> Row:
    """The row whose label, name or hash (prefix) is `name`; ambiguity or absence is an error listing the rows."""
    labels = {}
    for comparison in comparisons_:
        labels.update(comparison.labels)
    matches = {row for row, label in labels.items() if label == name}
    if not matches:
        runs = [run for c in comparisons_ for run in c.runs() if run.row[1] == "frozen"]
        # a name, else a checkpoint hash prefix (a family member's hash finds the family's row)
        matches = {run.row for run in runs if run.name in (name, f"{name} (control)")} or \
                  {run.row for run in runs if len(name) >= 4 and run.checkpoint.startswith(name)}
    if len(matches) != 1:
        shown = ", ".join(repr(labels[r]) for r in sorted(matches or labels, key=lambda r: labels[r]))
        what = "matches several encoders" if matches else "matches no encoder"
        raise ConfigError(f"--baseline {name!r} {what}; use one of: {shown} (or an encoder hash)")
    return matches.pop()


def pairing_failures(base: Run, other: Run, selection: str) -> list[str]:
    """Why `other` cannot be paired with `base` (same task and BC seed): every condition that fails."""
    where = f"{base.suite}/{base.task} seed {base.seed}"
    failures = []
    a, b = base.episode_seeds(selection), other.episode_seeds(selection)
    if a is None or b is None:
        failures.append(f"{where}: episode seeds not recorded")
    elif a != b:
        failures.append(f"{where}: episode seeds differ ({a[0]}..{a[-1]}, {len(a)} vs {b[0]}..{b[-1]}, {len(b)})")
    if base.demos != other.demos:
        failures.append(f"{where}: demos differ ({base.demos} vs {other.demos})")
    if base.protocol != other.protocol:
        failures.append(f"{where}: protocol differs ({protocol_difference(base.protocol, other.protocol)})")
    for key in sorted(set(base.input) & set(other.input)):
        if base.input[key] != other.input[key]:
            failures.append(f"{where}: encoder input differs ({key} {base.input[key]} vs {other.input[key]})")
    return failures


def paired_units(base: Run, other: Run, selection: str) -> np.ndarray:
    """Per pair (episode seed) other - base; seed-level when episode outcomes are not recorded."""
    x, y = other.outcomes(selection), base.outcomes(selection)
    if x is None or y is None:
        return np.array([other.score(selection) - base.score(selection)])
    return np.array([x[s] - y[s] for s in sorted(y)])


@dataclass
class Paired:
    """One encoder against the baseline, one selection: differences per task / suite / WA, and P(improvement)."""

    label: str
    failures: list[str]
    tasks: dict[tuple[str, str], Cell] = field(default_factory=dict)  # (suite, task) -> difference
    suites: dict[str, Cell] = field(default_factory=dict)
    weighted: Cell | None = None
    poi: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # suite or "WA" -> P(X > baseline)


def paired(comparison: Comparison, baseline: Row, row: Row, selection: str, reps: int = BOOTSTRAP_REPS) -> Paired:
    result = Paired(comparison.labels[row], [])
    pooled = pooled_suites(comparison)
    columns, seeds_of = {}, {}
    scores: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = defaultdict(lambda: ([], []))
    for suite, tasks in comparison.suites.items():
        for task in tasks:
            base, other = comparison.cells.get((baseline, suite, task), {}), comparison.cells.get((row, suite, task), {})
            seeds = sorted(set(base) & set(other))
            for seed in seeds:
                result.failures += pairing_failures(base[seed], other[seed], selection)
            if not seeds or result.failures:
                continue
            columns[(suite, task)] = np.concatenate([paired_units(base[s], other[s], selection) for s in seeds])
            seeds_of[(suite, task)] = len(seeds)
            for key in (suite, "WA") if suite in pooled else (suite,):
                scores[key][0].append(np.array([other[s].score(selection) for s in seeds]))
                scores[key][1].append(np.array([base[s].score(selection) for s in seeds]))
    if result.failures or not columns:
        return result
    result.tasks, result.suites, result.weighted = table_cells(columns, seeds_of, reps, pooled)
    one = len([s for s in result.suites if s in pooled]) == 1  # one pooled suite: WA's P(improvement) is that suite's
    for key, (x, y) in scores.items():
        if key != "WA" or not one:
            result.poi[key] = probability_of_improvement(x, y, min(reps, POI_REPS))
    if one and "WA" in scores:
        result.poi["WA"] = result.poi[next(s for s in result.suites if s in pooled)]
    return result


def _diff_text(c: Cell | None, expected_tasks: int) -> str:
    if c is None:
        return "-"
    return f"{c.mean:+.1f} [{c.low:+.1f}, {c.high:+.1f}]" + (f" ({c.tasks}/{expected_tasks} tasks)" if c.tasks < expected_tasks else "")


def _poi_text(p: tuple[float, float, float] | None) -> str:
    return "-" if p is None else f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]"


def paired_markdown(comparison: Comparison, baseline: Row, results: list[Paired], selection: str) -> str:
    """Per suite and WA: difference to the baseline [95%] and P(improvement) [95%]; per task the differences."""
    name = comparison.labels[baseline]
    title = TITLES[selection]
    suites = list(comparison.suites)
    total = sum(len(comparison.suites[s]) for s in pooled_suites(comparison))
    lines = [f"### Paired difference to `{name}`, {title}", "",
             "| encoder | " + " | ".join(f"{s}: diff | {s}: P(improvement)" for s in suites) + " | WA: diff | WA: P(improvement) |",
             "|---" * (2 * len(suites) + 3) + "|"]
    refused = []
    for p in results:
        if p.failures:
            refused.append(p)
            lines.append(f"| {p.label} | " + " | ".join(["not paired"] * (2 * len(suites) + 2)) + " |")
            continue
        row = []
        for s in suites:
            row += [_diff_text(p.suites.get(s), len(comparison.suites[s])), _poi_text(p.poi.get(s))]
        row += [_diff_text(p.weighted, total), _poi_text(p.poi.get("WA"))]
        lines.append(f"| {p.label} | " + " | ".join(row) + " |")
    for suite, tasks in comparison.suites.items():
        lines += ["", f"#### {suite}: paired difference to `{name}` per task, {title}", "",
                  "| encoder | " + " | ".join(tasks) + " | pairs per task |", "|---" * (len(tasks) + 2) + "|"]
        for p in results:
            if p.failures:
                continue
            cells = [p.tasks.get((suite, t)) for t in tasks]
            pairs = sorted({c.units for c in cells if c})
            lines.append(f"| {p.label} | " + " | ".join(_diff_text(c, 1) for c in cells) + " | "
                         + ("/".join(map(str, pairs)) or "-") + " |")
    lines += ["", wa_text(comparison) + "."]
    for p in refused:
        lines.append("")
        lines.append(f"Not paired with `{name}`: {p.label}: " + "; ".join(dict.fromkeys(p.failures)))
    return "\n".join(lines) + "\n"
