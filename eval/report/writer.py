"""`stp report`: report.md and its plots from BC results files."""

from __future__ import annotations

import argparse
import re
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Sequence

from eval.records import read_records
from eval.report.plots import plot, plot_paired, plot_profiles
from eval.report.runs import SELECTIONS, Comparison, collect_runs, comparisons, family_checkpoints
from eval.report.stats import BOOTSTRAP_REPS, POI_REPS
from eval.report.tables import Table, build_table, find_baseline, markdown, paired, paired_markdown
from stp.errors import ConfigError, DataError
from stp.io import writable_folder, write_text_atomic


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
    for name, per_suite in sorted(family_checkpoints(comparison.runs()).items()):
        lines.append(f"- {name}: one checkpoint per suite, " + ", ".join(f"{suite} [{digest[:8]}]" for suite, digest in per_suite.items()))
    return "\n".join(lines)


STATISTICS = ("Cells: mean over the selected evaluation's episodes of all seeds [95% stratified bootstrap interval, "
              "resampling episodes within each task; seed means where episodes are not recorded]. "
              "\"best\" is the max over a run's evaluations and so biased upwards; \"last\" is not.")


# The plots a report writes into its folder (prefixed c{k}- with several comparisons): another report's are stale there.
REPORT_PLOT = re.compile(r"(c\d+-)?(best|last|profile|paired_best|paired_last)\.png")
MIN_EPISODES = 10  # fewer resampled episodes per task than this make a 95% bootstrap interval mean little


def few_episodes_warning(table: Table) -> str:
    """A warning (on stderr and in the report) for the task cells resting on fewer than MIN_EPISODES
    episodes: their intervals are too narrow to trust (one episode gives `0.0 [0.0, 0.0]`)."""
    few = sorted((encoder, task, cell.units) for (encoder, _, task), cell in table.task_cells.items() if cell.units < MIN_EPISODES)
    if not few:
        return ""
    shown = ", ".join(f"{encoder} / {task}: {units}" for encoder, task, units in few[:6]) + (" ..." if len(few) > 6 else "")
    line = (f"Warning: too few episodes for an interval in {len(few)} cell(s) (episodes per task, fewer than {MIN_EPISODES}: "
            f"{shown}); the 95% intervals there understate the uncertainty. Evaluate more episodes (protocol `episodes`, seeds).")
    print(f"warning: {line[len('Warning: '):]}", file=sys.stderr)
    return line + "\n\n"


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
        text += few_episodes_warning(tables["last"])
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
        write_text_atomic(out / "report.md", text)
        written = {name for name, draw in plots if draw(out / name) is not None}
        for stale in out.iterdir():  # an earlier report's plots this one does not redraw (e.g. c2-best.png)
            if REPORT_PLOT.fullmatch(stale.name) and stale.name not in written:
                stale.unlink()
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


STP_COMMANDS = {"report": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", help="results JSONL files (or run folders holding results.jsonl)")
    parser.add_argument("--out", default=None, help="folder for report.md and the plots (best.png, last.png, profile.png, paired_*.png)")
    parser.add_argument("--baseline", default=None, help="encoder (name, `name [hash8]` or hash) to pair every other encoder with")
    parser.add_argument("--reps", type=int, default=BOOTSTRAP_REPS, metavar="N",
                        help=f"bootstrap resamples of the intervals (default {BOOTSTRAP_REPS}; fewer: a quicker draft)")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    if args.reps < 100:
        raise ConfigError(f"--reps {args.reps}: at least 100 resamples are needed for a 95% interval")
    print(write_report(args.results, args.out, args.baseline, args.reps), end="")
    if args.out:
        print(f"\nwrote {Path(args.out) / 'report.md'} and the plots")
    return 0
