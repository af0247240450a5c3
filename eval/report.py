"""Result tables and plots from BC results JSONL files (`stp report`).

The layout is the STP paper's Table 1: per task, the average per suite, and the weighted average
over suites (weights = number of tasks, i.e. the mean over all tasks, which is how the paper's WA
column is computed). Each cell is the mean over seeds with a 95% bootstrap interval over seeds
(percentile method, 10,000 resamples, fixed generator, so a report is reproducible). Two
selections per run (one run = one encoder x suite x task x seed):
- best: the maximum over the run's evaluations (the papers' `highest_success` convention),
- last: the final evaluation.
Records are deduplicated on (run_id, epoch), keeping the latest; only complete runs (a record with
`final: true`) are counted, the others are listed as incomplete.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

BOOTSTRAP_SAMPLES = 10_000
SELECTIONS = ("best", "last")
SUITE_ORDER = ("metaworld", "kitchen", "dmcontrol")  # Table 1's column order; other suites follow by name


def read_records(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """All records of the JSONL files (a folder means its results.jsonl); bad lines are errors naming file:line."""
    records = []
    for path in paths:
        path = Path(path)
        if path.is_dir():
            path = path / "results.jsonl"
        if not path.is_file():
            raise FileNotFoundError(f"results file {path} not found")
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as error:
                raise ValueError(f"{path}:{number}: not valid JSON ({error})") from None
            missing = [k for k in ("run_id", "encoder", "suite", "task", "seed", "epoch", "value") if k not in record]
            if missing:
                raise ValueError(f"{path}:{number}: record lacks field(s) {missing}")
            records.append(record)
    return records


def encoder_label(record: dict[str, Any]) -> str:
    encoder = record["encoder"]
    name = encoder.get("name") if isinstance(encoder, dict) else str(encoder)
    return f"{name} (E2E FT)" if record.get("mode") == "finetune" else str(name)


@dataclass
class Runs:
    """Per (encoder label, suite, task): seed -> {"best": v, "last": v}; plus incomplete run ids."""

    values: dict[tuple[str, str, str], dict[int, dict[str, float]]] = field(default_factory=lambda: defaultdict(dict))
    incomplete: list[str] = field(default_factory=list)


def collect_runs(records: Sequence[dict[str, Any]]) -> Runs:
    latest: dict[tuple[str, int], dict[str, Any]] = {}
    for record in records:  # later records (a rerun) replace earlier ones
        latest[(record["run_id"], int(record["epoch"]))] = record
    by_run: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for record in latest.values():
        by_run[record["run_id"]].append(record)
    runs = Runs()
    for run_id, evaluations in sorted(by_run.items()):
        evaluations.sort(key=lambda r: int(r["epoch"]))
        if not any(r.get("final") for r in evaluations):
            runs.incomplete.append(run_id)
            continue
        first = evaluations[0]
        key = (encoder_label(first), first["suite"], first["task"])
        runs.values[key][int(first["seed"])] = {
            "best": max(float(r["value"]) for r in evaluations),
            "last": float(evaluations[-1]["value"]),
        }
    return runs


def bootstrap_mean(per_task: Sequence[np.ndarray], samples: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> tuple[float, float, float]:
    """Mean over tasks of the mean over seeds, and its 95% percentile interval from resampling seeds per task."""
    rng = np.random.default_rng(seed)
    point = float(np.mean([v.mean() for v in per_task]))
    replicates = np.zeros(samples)
    for values in per_task:
        index = rng.integers(0, len(values), size=(samples, len(values)))
        replicates += values[index].mean(axis=1)
    replicates /= len(per_task)
    low, high = np.percentile(replicates, [2.5, 97.5])
    return point, float(low), float(high)


@dataclass
class Cell:
    mean: float
    low: float
    high: float
    seeds: int
    tasks: int

    def text(self) -> str:
        return f"{self.mean:.1f} [{self.low:.1f}, {self.high:.1f}]"


@dataclass
class Table:
    """Cells for one selection ("best" or "last")."""

    selection: str
    encoders: list[str]
    suites: dict[str, list[str]]  # suite -> its tasks (sorted)
    task_cells: dict[tuple[str, str, str], Cell]  # (encoder, suite, task)
    suite_cells: dict[tuple[str, str], Cell]  # (encoder, suite)
    weighted: dict[str, Cell]  # encoder -> weighted average over suites


def build_table(runs: Runs, selection: str) -> Table:
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    encoders = sorted({key[0] for key in runs.values})
    suites: dict[str, set[str]] = defaultdict(set)
    for _, suite, task in runs.values:
        suites[suite].add(task)
    order = sorted(suites, key=lambda s: (SUITE_ORDER.index(s) if s in SUITE_ORDER else len(SUITE_ORDER), s))
    table = Table(selection, encoders, {s: sorted(suites[s]) for s in order}, {}, {}, {})
    for encoder in encoders:
        all_tasks = []
        for suite, tasks in table.suites.items():
            per_task = []
            for task in tasks:
                seeds = runs.values.get((encoder, suite, task))
                if not seeds:
                    continue
                values = np.array([seeds[s][selection] for s in sorted(seeds)], dtype=np.float64)
                table.task_cells[(encoder, suite, task)] = Cell(*bootstrap_mean([values]), seeds=len(values), tasks=1)
                per_task.append(values)
            if per_task:
                table.suite_cells[(encoder, suite)] = Cell(*bootstrap_mean(per_task), seeds=min(len(v) for v in per_task), tasks=len(per_task))
                all_tasks.extend(per_task)
        if all_tasks:
            table.weighted[encoder] = Cell(*bootstrap_mean(all_tasks), seeds=min(len(v) for v in all_tasks), tasks=len(all_tasks))
    return table


def markdown(table: Table) -> str:
    """The summary table (suites + weighted average, Table 1) and one per-task table per suite."""
    title = {"best": "best evaluation (max over evaluations, then mean over seeds)", "last": "last evaluation"}[table.selection]
    lines = [f"### Summary, {title}", ""]

    def cell(c: Cell | None, expected_tasks: int) -> str:
        if c is None:
            return "-"
        mark = f" ({c.tasks}/{expected_tasks} tasks)" if c.tasks < expected_tasks else ""
        return c.text() + mark

    suites = list(table.suites)
    total_tasks = sum(len(t) for t in table.suites.values())
    lines.append("| encoder | " + " | ".join(suites) + " | WA |")
    lines.append("|---" * (len(suites) + 2) + "|")
    for encoder in table.encoders:
        row = [cell(table.suite_cells.get((encoder, s)), len(table.suites[s])) for s in suites]
        row.append(cell(table.weighted.get(encoder), total_tasks))
        lines.append(f"| {encoder} | " + " | ".join(row) + " |")
    for suite, tasks in table.suites.items():
        lines += ["", f"#### {suite}, {title}", ""]
        lines.append("| encoder | " + " | ".join(tasks) + " | average | seeds |")
        lines.append("|---" * (len(tasks) + 3) + "|")
        for encoder in table.encoders:
            row = [cell(table.task_cells.get((encoder, suite, t)), 1) for t in tasks]
            average = table.suite_cells.get((encoder, suite))
            row.append(cell(average, len(tasks)))
            seeds = sorted({table.task_cells[(encoder, suite, t)].seeds for t in tasks if (encoder, suite, t) in table.task_cells})
            row.append("/".join(str(s) for s in seeds) or "-")
            lines.append(f"| {encoder} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def plot(table: Table, path: str | Path) -> Path:
    """Grouped bars per encoder with 95% intervals as error bars: one panel per suite (its tasks and
    average) and, with several suites, a summary panel (suite averages and WA)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    fig.suptitle(f"{table.selection} evaluation, mean over seeds, 95% bootstrap interval", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def protocols(records: Sequence[dict[str, Any]]) -> str:
    """One line per distinct evaluation protocol in the records: what the numbers were measured with."""
    seen: dict[tuple, dict[str, set]] = {}
    for r in records:
        proto = r.get("protocol", {})
        key = (r["suite"], r.get("profile", "?"), r.get("mode", "frozen"), r.get("episodes"), proto.get("horizon"),
               r.get("demos", {}).get("episodes"), r.get("epochs"), proto.get("image_size"), proto.get("history_window"))
        entry = seen.setdefault(key, {"seeds": set(), "epochs": set(), "encoders": set()})
        entry["seeds"].add(int(r["seed"]))
        entry["epochs"].add(int(r["epoch"]))
        entry["encoders"].add(encoder_label(r))
    lines = []
    for (suite, profile, mode, episodes, horizon, demos, epochs, size, k), entry in sorted(seen.items(), key=str):
        lines.append(f"- {suite} `{profile}` ({mode}): {episodes} episodes per evaluation x base seeds "
                     f"{sorted(entry['seeds'])}, horizon {horizon}, {demos} demos, {size} px, history {k}, "
                     f"{epochs} epochs evaluated at {sorted(entry['epochs'])}; encoders {sorted(entry['encoders'])}")
    return "\n".join(lines)


def write_report(paths: Sequence[str | Path], out: str | Path | None = None) -> str:
    """Markdown for both selections (returned); with `out`, also report.md and best.png / last.png there."""
    records = read_records(paths)
    runs = collect_runs(records)
    if not runs.values:
        raise ValueError(f"no complete runs in {[str(p) for p in paths]} ({len(runs.incomplete)} incomplete)")
    sources = ", ".join(str(p) for p in paths)
    text = f"## BC results\n\nFrom {sources}. Cells: mean over seeds [95% bootstrap interval over seeds].\n\n"
    text += f"Protocols:\n{protocols(records)}\n\n"
    tables = {selection: build_table(runs, selection) for selection in SELECTIONS}
    text += "\n".join(markdown(tables[s]) for s in SELECTIONS)
    if runs.incomplete:
        text += f"\nIncomplete runs not counted: {len(runs.incomplete)} ({', '.join(runs.incomplete)})\n"
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "report.md").write_text(text)
        for selection, table in tables.items():
            plot(table, out / f"{selection}.png")
    return text


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", help="results JSONL files (or run folders holding results.jsonl)")
    parser.add_argument("--out", default=None, help="folder for report.md, best.png and last.png")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    print(write_report(args.results, args.out), end="")
    if args.out:
        print(f"\nwrote {Path(args.out) / 'report.md'}, best.png, last.png")
    return 0
