"""Runs and comparisons: BC records grouped into complete runs (one encoder x suite x task x BC seed), rows
keyed by encoder identity, and the sets of runs that may be compared (one protocol per suite, one demo set per task)."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from eval.records import DEMO_RECIPE, BCRecord, as_record
from stp.errors import DataError


SELECTIONS = ("best", "last")


SUITE_ORDER = ("metaworld", "kitchen", "dmcontrol")  # Table 1's column order; other suites follow by name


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
        self.checkpoint = str(first.encoder["hash"])  # this run's encoder weights
        self.row: Row = (self.checkpoint, first.mode)  # a family's runs share one row (merge_families)
        self.name = str(first.encoder.get("name") or first.encoder["hash"])
        if first.encoder.get("control") and "(control)" not in self.name:  # `stp bc --encoder state --name state`
            self.name += " (control)"
        self.suite, self.task, self.seed = first.suite, first.task, int(first.seed)
        self.profile = first.profile
        self.protocol = task_protocol(first.protocol, first.task)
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
    return merge_families(runs), incomplete


def merge_families(runs: list[Run]) -> list[Run]:
    """One row per encoder family: a name whose checkpoints differ per suite but are one per suite (`mae-post`,
    post-pre-trained on each suite's demos, as in the paper's Table 1) becomes one row `family:NAME`; a name with
    two checkpoints in one suite keeps a row per checkpoint."""
    checkpoints: dict[tuple[str, str], dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for run in runs:
        checkpoints[(run.name, run.row[1])][run.suite].add(run.checkpoint)
    for run in runs:
        per_suite = checkpoints[(run.name, run.row[1])]
        several = len({c for cs in per_suite.values() for c in cs}) > 1
        if several and all(len(cs) == 1 for cs in per_suite.values()):
            run.row = (f"family:{run.name}", run.row[1])
    return runs


def family_checkpoints(runs: Iterable[Run]) -> dict[str, dict[str, str]]:
    """Family name -> suite -> its checkpoint's hash (the list printed under a report's tables)."""
    result: dict[str, dict[str, str]] = defaultdict(dict)
    for run in runs:
        if run.row[0].startswith("family:"):
            result[run.name][run.suite] = run.checkpoint
    return dict(result)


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


def task_protocol(protocol: dict[str, Any], task: str) -> dict[str, Any]:
    """A record's protocol as it applies to its task: of `expert_returns` only the task's own entry (the one its
    score divides by), so that tasks run with their own `--set expert_returns.TASK=...` share one protocol; no demo
    recipe (`DEMO_RECIPE`: records of 2026-12-18 carried it; the demos' hash says which demos a run used)."""
    protocol = {k: v for k, v in protocol.items() if k not in DEMO_RECIPE}
    if not isinstance(protocol.get("expert_returns"), dict):
        return protocol
    own = {k: v for k, v in protocol["expert_returns"].items() if k == task}
    return {**protocol, "expert_returns": own}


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
        shared = {k: v for k, v in run.protocol.items() if k != "expert_returns"}  # per task: checked when paired
        groups[(run.suite, run.profile, json.dumps(shared, sort_keys=True))].append(run)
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
