"""Result tables, paired comparisons and plots from BC results JSONL files (`stp report`).

The layout is the STP paper's Table 1: per task, the average per suite, and the weighted average
over suites (weights = number of tasks, i.e. the mean over all tasks, which is how the paper's WA
column is computed). Two selections per run (one run = one encoder x suite x task x BC seed):
- best: the run's evaluation with the highest value (the papers' `highest_success` convention; a
  max over noisy evaluations, so optimistically biased),
- last: the final evaluation.

Identity. A row is an encoder identity, `(encoder hash, mode)`, never its display name: two
checkpoints that share a name are two rows, labelled `name [hash8]`. Runs are compared only under
one protocol: records are grouped by (suite, profile, protocol) into comparisons that are reported
separately, and one task's runs on two demo sets (`demos.hash`, or root / episodes / frames) are
refused. Records are deduplicated on (run_id, epoch), keeping the latest (a rerun); only complete
runs (a record with `final: true`) count, the others are listed as incomplete.

Statistics (rliable; Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"):
- a cell is the mean over the selected evaluation's episodes of all seeds, with a 95% stratified
  bootstrap interval (percentile) that resamples episodes within each task; records without
  per-episode outcomes fall back to resampling seed means;
- IQM: the interquartile mean of the run scores (seeds x tasks), with >= 4 runs;
- `--baseline NAME`: per task, suite and overall (WA), the paired difference to the baseline
  (pairs: same task, BC seed and episode seed, so the same scene and demos) with a 95% stratified
  bootstrap interval over the pairs, and rliable's probability of improvement over run scores;
  pairs whose episode seeds, demos, protocol or encoder input differ are refused, naming why;
- performance profiles of the run scores with 95% intervals (profile.png).
Bootstraps use a fixed seed, so a report is reproducible.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from eval.records import BCRecord, as_record, read_records
from stp.errors import ConfigError, DataError
from stp.io import atomic_write, writable_folder

BOOTSTRAP_REPS = 5_000  # intervals of means and paired differences (arch loops in Python: ~0.1-1 ms a resample)
POI_REPS = 1_000  # probability of improvement, IQM and profiles: a costlier function per resample (Mann-Whitney per task)
SELECTIONS = ("best", "last")
SUITE_ORDER = ("metaworld", "kitchen", "dmcontrol")  # Table 1's column order; other suites follow by name
MIN_IQM_RUNS = 4  # below this the 25% trimmed mean trims nothing or almost everything

Row = tuple[str, str]  # (encoder hash, mode)


def demos_id(record: BCRecord) -> str:
    """The demo set a run was trained on: its dataset fingerprint, else root / episodes / frames."""
    demos = record.demos or {}
    if demos.get("hash"):
        return str(demos["hash"])
    return json.dumps([demos.get("root"), demos.get("episodes"), demos.get("frames")])


def encoder_input(record: BCRecord) -> dict[str, int]:
    """What the encoder saw: image_size and num_tokens where the record has them."""
    encoder = record.encoder
    return {k: encoder[k] for k in ("image_size", "num_tokens") if encoder.get(k) is not None}


@dataclass
class Run:
    """One complete BC run and its evaluations (sorted by epoch)."""

    run_id: str
    evaluations: list[BCRecord]

    def __post_init__(self) -> None:
        first = self.evaluations[0]
        self.row: Row = (first.encoder["hash"], first.mode)
        self.name = str(first.encoder.get("name") or first.encoder["hash"])
        self.suite, self.task, self.seed = first.suite, first.task, int(first.seed)
        self.profile = first.profile
        self.protocol = first.protocol
        self.demos = demos_id(first)
        self.input = encoder_input(first)

    def selected(self, selection: str) -> BCRecord:
        """The final evaluation, or the first one with the highest value."""
        if selection == "last":
            return self.evaluations[-1]
        return max(self.evaluations, key=lambda r: float(r.value))

    def score(self, selection: str) -> float:
        return float(self.selected(selection).value)

    def outcomes(self, selection: str) -> dict[int, float] | None:
        """Episode seed -> that episode's value (success in %, or the suite's score)."""
        return self.selected(selection).outcomes

    def episode_seeds(self, selection: str) -> list[int] | None:
        outcomes = self.outcomes(selection)
        if outcomes is not None:
            return sorted(outcomes)
        span = self.selected(selection).episode_seeds
        return list(range(span[0], span[1] + 1)) if span else None


def collect_runs(records: Sequence[BCRecord | dict[str, Any]]) -> tuple[list[Run], list[str]]:
    """(complete runs, incomplete run ids): the latest record per (run_id, epoch); a run never replaces another.
    `records`: BCRecords, or their JSON objects."""
    latest: dict[tuple[str, int], BCRecord] = {}
    for record in map(as_record, records):  # later records (a rerun) replace earlier ones of the same run
        latest[(record.run_id, int(record.epoch))] = record
    by_run: dict[str, list[BCRecord]] = defaultdict(list)
    for record in latest.values():
        by_run[record.run_id].append(record)
    runs, incomplete = [], []
    for rid, evaluations in sorted(by_run.items()):
        evaluations.sort(key=lambda r: int(r.epoch))
        if not any(r.final for r in evaluations):
            incomplete.append(rid)
            continue
        hashes = {r.encoder["hash"] for r in evaluations}
        if len(hashes) > 1:
            raise DataError(f"run {rid} has records of several encoders {sorted(hashes)}: run ids must be unique per encoder")
        runs.append(Run(rid, evaluations))
    return runs, incomplete


def row_labels(runs: Sequence[Run]) -> dict[Row, str]:
    """Display names; a name shared by several encoder hashes gets `[hash8]`, a finetuned row `(E2E FT)`."""
    names: dict[Row, set[str]] = defaultdict(set)
    for run in runs:
        names[run.row].add(run.name)
    base = {row: " / ".join(sorted(n)) for row, n in names.items()}
    hashes: dict[str, set[str]] = defaultdict(set)
    for (digest, mode), name in base.items():
        hashes[name].add(digest)
    labels = {}
    for (digest, mode), name in base.items():
        label = f"{name} [{digest[:8]}]" if len(hashes[name]) > 1 else name
        labels[(digest, mode)] = f"{label} (E2E FT)" if mode == "finetune" else label
    return labels


def protocol_difference(a: dict[str, Any], b: dict[str, Any]) -> str:
    """`key a vs b` for every protocol field that differs."""
    keys = sorted(set(a) | set(b), key=str)
    return ", ".join(f"{k} {a.get(k)!r} vs {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)) or "nothing"


@dataclass
class Comparison:
    """Runs that may be compared: per suite one (profile, protocol); per task one demo set."""

    suites: dict[str, list[str]]  # suite -> its tasks (sorted), in Table 1 order
    protocols: dict[str, tuple[str, dict[str, Any]]]  # suite -> (profile, protocol)
    cells: dict[tuple[Row, str, str], dict[int, Run]]  # (row, suite, task) -> BC seed -> run
    rows: list[Row]
    labels: dict[Row, str]
    title: str = ""

    def runs(self) -> list[Run]:
        return [run for seeds in self.cells.values() for run in seeds.values()]


def suite_order(suites: Iterable[str]) -> list[str]:
    return sorted(set(suites), key=lambda s: (SUITE_ORDER.index(s) if s in SUITE_ORDER else len(SUITE_ORDER), s))


def comparisons(runs: Sequence[Run]) -> list[Comparison]:
    """Group runs by (suite, profile, protocol): one comparison when every suite has one protocol (Table 1
    over all suites), else one per group. One task's runs on two demo sets, or two runs of one encoder,
    task and seed under one protocol, are errors."""
    if not runs:
        return []
    labels = row_labels(runs)
    groups: dict[tuple[str, str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.suite, run.profile, json.dumps(run.protocol, sort_keys=True))].append(run)
    for (suite, profile, _), members in groups.items():
        demos: dict[str, dict[str, Run]] = defaultdict(dict)
        for run in members:
            demos[run.task].setdefault(run.demos, run)
        for task, sets in demos.items():
            if len(sets) > 1:
                shown = "; ".join(f"{d} (run {r.run_id})" for d, r in sorted(sets.items()))
                raise DataError(f"{suite} task {task!r} (profile {profile}) has runs on {len(sets)} demo sets: {shown}; "
                                f"runs on different demos are not comparable, report them separately")
    per_suite = defaultdict(list)
    for key in groups:
        per_suite[key[0]].append(key)
    if all(len(keys) == 1 for keys in per_suite.values()):
        partitions = [list(groups)]
    else:
        partitions = [[key] for key in sorted(groups, key=lambda k: (suite_order(per_suite).index(k[0]), k[1], k[2]))]
    result = []
    for number, keys in enumerate(partitions, start=1):
        cells: dict[tuple[Row, str, str], dict[int, Run]] = defaultdict(dict)
        tasks: dict[str, set[str]] = defaultdict(set)
        protocols = {}
        for key in keys:
            for run in groups[key]:
                seeds = cells[(run.row, run.suite, run.task)]
                if run.seed in seeds:
                    raise DataError(f"two runs ({seeds[run.seed].run_id}, {run.run_id}) of encoder {labels[run.row]} on "
                                    f"{run.suite}/{run.task} seed {run.seed} under one protocol and demo set")
                seeds[run.seed] = run
                tasks[run.suite].add(run.task)
                protocols[run.suite] = (run.profile, run.protocol)
        rows = sorted({row for row, _, _ in cells}, key=lambda r: labels[r])
        title = ""
        if len(partitions) > 1:
            suite, profile, _ = keys[0]
            others = [k for k in per_suite[suite] if k != keys[0]]
            diff = "; ".join(protocol_difference(protocols[suite][1], groups[k][0].protocol) for k in others)
            title = f"Comparison {number} of {len(partitions)}: {suite} `{profile}`" + (f" (protocol differs from the other {suite} results: {diff})" if diff else "")
        result.append(Comparison({s: sorted(tasks[s]) for s in suite_order(tasks)}, protocols, dict(cells), rows,
                                 {r: labels[r] for r in rows}, title))
    return result


def single_comparison(runs: Sequence[Run] | Comparison) -> Comparison:
    """The one comparison of `runs`; an error naming the protocol difference if they hold several."""
    if isinstance(runs, Comparison):
        return runs
    found = comparisons(runs)
    if len(found) != 1:
        raise DataError(f"the runs hold {len(found)} comparisons, not one table: "
                        + " | ".join(c.title or "?" for c in found))
    return found[0]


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


def table_cells(columns: dict[tuple[str, str], np.ndarray], seeds: dict[tuple[str, str], int], reps: int
                ) -> tuple[dict[tuple[str, str], Cell], dict[str, Cell], Cell]:
    """Per (suite, task) column of units: the task means, suite averages and WA (mean of task means), with
    intervals from one stratified bootstrap, so every cell of a row comes from the same resamples."""
    keys = list(columns)
    suites = list(dict.fromkeys(suite for suite, _ in keys))
    members = [[i for i, (s, _) in enumerate(keys) if s == suite] for suite in suites]

    def statistics(cols: list[np.ndarray]) -> np.ndarray:
        means = np.array([c.mean() for c in cols])
        return np.array([*means, *(means[m].mean() for m in members), means.mean()])

    points, lows, highs = estimate_all([columns[k] for k in keys], statistics, reps)

    def cell(i: int, index: list[int]) -> Cell:
        return Cell(float(points[i]), float(lows[i]), float(highs[i]), seeds=min(seeds[keys[j]] for j in index),
                    tasks=len(index), units=min(len(columns[keys[j]]) for j in index))

    tasks = {key: cell(i, [i]) for i, key in enumerate(keys)}
    per_suite = {suite: cell(len(keys) + n, members[n]) for n, suite in enumerate(suites)}
    return tasks, per_suite, cell(len(points) - 1, list(range(len(keys))))


def build_table(runs: Sequence[Run] | Comparison, selection: str, reps: int = BOOTSTRAP_REPS) -> Table:
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    comparison = single_comparison(runs)
    labels = comparison.labels
    table = Table(selection, [labels[r] for r in comparison.rows], comparison.suites, {}, {}, {})
    for row in comparison.rows:
        label = labels[row]
        columns, seeds_of, scores = {}, {}, []
        for suite, tasks in comparison.suites.items():
            for task in tasks:
                seeds = comparison.cells.get((row, suite, task))
                if seeds:
                    columns[(suite, task)] = task_units(seeds, selection)
                    seeds_of[(suite, task)] = len(seeds)
                    scores.append(np.array([seeds[s].score(selection) for s in sorted(seeds)]))
        if not columns:
            continue
        tasks, suites, weighted = table_cells(columns, seeds_of, reps)
        table.task_cells.update({(label, suite, task): c for (suite, task), c in tasks.items()})
        table.suite_cells.update({(label, suite): c for suite, c in suites.items()})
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
    total_tasks = sum(len(t) for t in table.suites.values())
    lines.append("| encoder | " + " | ".join(suites) + " | WA |")
    lines.append("|---" * (len(suites) + 2) + "|")
    for encoder in table.encoders:
        row = [_cell_text(table.suite_cells.get((encoder, s)), len(table.suites[s])) for s in suites]
        row.append(_cell_text(table.weighted.get(encoder), total_tasks))
        lines.append(f"| {encoder} | " + " | ".join(row) + " |")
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


# ---------------------------------------------------------------- paired comparisons with a baseline


def find_baseline(comparisons_: Sequence[Comparison], name: str) -> Row:
    """The row whose label, name or hash (prefix) is `name`; ambiguity or absence is an error listing the rows."""
    labels = {}
    for comparison in comparisons_:
        labels.update(comparison.labels)
    matches = {row for row, label in labels.items() if label == name}
    if not matches:
        names = {run.row: run.name for c in comparisons_ for run in c.runs()}
        matches = {row for row in labels if names.get(row) == name and row[1] == "frozen"} or \
                  {row for row in labels if len(name) >= 4 and row[0].startswith(name) and row[1] == "frozen"}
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


def paired(comparison: Comparison, baseline: Row, row: Row, selection: str, reps: int = BOOTSTRAP_REPS) -> Paired:
    result = Paired(comparison.labels[row], [])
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
            for key in (suite, "WA"):
                scores[key][0].append(np.array([other[s].score(selection) for s in seeds]))
                scores[key][1].append(np.array([base[s].score(selection) for s in seeds]))
    if result.failures or not columns:
        return result
    result.tasks, result.suites, result.weighted = table_cells(columns, seeds_of, reps)
    one = len(result.suites) == 1  # one suite: WA's P(improvement) is that suite's
    for key, (x, y) in scores.items():
        if key != "WA" or not one:
            result.poi[key] = probability_of_improvement(x, y, min(reps, POI_REPS))
    if one:
        result.poi["WA"] = next(iter(result.poi.values()))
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
    total = sum(len(t) for t in comparison.suites.values())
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
    for p in refused:
        lines.append("")
        lines.append(f"Not paired with `{name}`: {p.label}: " + "; ".join(dict.fromkeys(p.failures)))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> Path:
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


# ---------------------------------------------------------------- the report


def protocols(comparison: Comparison) -> str:
    """One line per suite: what the numbers were measured with, and what each encoder saw."""
    lines = []
    for suite, (profile, proto) in comparison.protocols.items():
        runs = [r for r in comparison.runs() if r.suite == suite]
        first = runs[0].evaluations[0]
        epochs = sorted({int(e.epoch) for r in runs for e in r.evaluations})
        mode = "/".join(sorted({r.row[1] for r in runs}))
        lines.append(f"- {suite} `{profile}` ({mode}): {proto.get('episodes', first.episodes)} episodes per evaluation "
                     f"x base seeds {sorted({r.seed for r in runs})}, horizon {proto.get('horizon')}, "
                     f"{(first.demos or {}).get('episodes')} demos, {proto.get('image_size')} px, "
                     f"history {proto.get('history_window')}, {first.epochs} epochs evaluated at {epochs}; "
                     f"encoders {sorted({comparison.labels[r.row] for r in runs})}")
    inputs: dict[str, set[str]] = defaultdict(set)
    for run in comparison.runs():
        inputs[comparison.labels[run.row]].add(", ".join(f"{k} {v}" for k, v in sorted(run.input.items())) or "not recorded")
    if len({frozenset(v) for v in inputs.values()}) > 1:
        lines.append("- encoder input differs between encoders: " + "; ".join(f"{k}: {' | '.join(sorted(v))}" for k, v in sorted(inputs.items())))
    elif len(inputs) > 1 and all(v == {"not recorded"} for v in inputs.values()):
        lines.append("- encoder input (image_size, num_tokens) not recorded: not checked to be the same for every encoder")
    return "\n".join(lines)


STATISTICS = ("Cells: mean over the selected evaluation's episodes of all seeds [95% stratified bootstrap interval, "
              "resampling episodes within each task; seed means where episodes are not recorded]. "
              "\"best\" is the max over a run's evaluations and so biased upwards; \"last\" is not.")


def write_report(paths: Sequence[str | Path], out: str | Path | None = None, baseline: str | None = None,
                 reps: int = BOOTSTRAP_REPS) -> str:
    """Markdown for both selections (returned); with `out`, also report.md and the PNGs there
    (best.png, last.png, profile.png, with a baseline paired_best.png / paired_last.png; prefixed
    `c{k}-` when the results hold several comparisons)."""
    if out is not None:
        out = writable_folder(out, "--out")  # before the work
    records = read_records(paths)
    runs, incomplete = collect_runs(records)
    if not runs:
        raise DataError(f"no complete runs in {[str(p) for p in paths]} ({len(incomplete)} incomplete)")
    found = comparisons(runs)
    base_row = find_baseline(found, baseline) if baseline else None
    sources = ", ".join(str(p) for p in paths)
    text = f"## BC results\n\nFrom {sources}. {STATISTICS}\n\n"
    plots: list[tuple[str, Callable[[Path], Any]]] = []
    for number, comparison in enumerate(found, start=1):
        prefix = f"c{number}-" if len(found) > 1 else ""
        if comparison.title:
            text += f"## {comparison.title}\n\n"
        text += f"Protocols:\n{protocols(comparison)}\n\n"
        tables = {selection: build_table(comparison, selection, reps) for selection in SELECTIONS}
        text += "\n".join(markdown(tables[s]) for s in SELECTIONS)
        for selection, table in tables.items():
            plots.append((f"{prefix}{selection}.png", lambda p, t=table: plot(t, p)))
        plots.append((f"{prefix}profile.png", lambda p, c=comparison: plot_profiles(c, p, min(reps, POI_REPS))))
        if base_row is None:
            continue
        if base_row not in comparison.rows:
            text += f"\nNo paired differences here: the baseline `{baseline}` has no runs under this protocol and demo set.\n"
            continue
        for selection in SELECTIONS:
            results = [paired(comparison, base_row, row, selection, reps) for row in comparison.rows if row != base_row]
            text += "\n" + paired_markdown(comparison, base_row, results, selection)
            plots.append((f"{prefix}paired_{selection}.png", lambda p, c=comparison, r=results, s=selection: plot_paired(c, base_row, r, s, p)))
    if incomplete:
        text += f"\nIncomplete runs not counted: {len(incomplete)} ({', '.join(incomplete)})\n"
    text += videos_markdown(paths, out)
    if out is not None:
        with atomic_write(out / "report.md") as tmp:
            Path(tmp).write_text(text)
        for name, draw in plots:
            draw(out / name)
    return text


def videos_markdown(paths: Sequence[str | Path], out: str | Path | None = None) -> str:
    """Links to the rollout videos `stp bc --videos k` saved beside the results (`{run}/videos/{encoder}/{task}/`:
    grid.png and one MP4 per episode), relative to the report's folder when there is one; "" without videos."""
    import os

    lines = []
    for path in paths:
        run = Path(path) if Path(path).is_dir() else Path(path).parent
        for grid in sorted((run / "videos").glob("*/*/grid.png")):
            encoder, task = grid.parent.parent.name, grid.parent.name
            link = lambda p: Path(os.path.relpath(p.resolve(), Path(out).resolve())).as_posix() if out is not None else str(p)
            clips = ", ".join(f"[{mp4.stem}]({link(mp4)})" for mp4 in sorted(grid.parent.glob("*.mp4")))
            lines.append(f"- {encoder}, {task}: ![grid]({link(grid)}) {clips}")
    return "\n## Rollout videos\n\n" + "\n".join(lines) + "\n" if lines else ""


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", help="results JSONL files (or run folders holding results.jsonl)")
    parser.add_argument("--out", default=None, help="folder for report.md and the plots (best.png, last.png, profile.png, paired_*.png)")
    parser.add_argument("--baseline", default=None, help="encoder (name, `name [hash8]` or hash) to pair every other encoder with")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    print(write_report(args.results, args.out, args.baseline), end="")
    if args.out:
        print(f"\nwrote {Path(args.out) / 'report.md'} and the plots")
    return 0
