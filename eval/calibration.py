"""The calibration gate: which tasks of a protocol can tell encoders apart (`stp calibrate`).

    stp calibrate RESULTS.jsonl ... [--out page.md] [--json gate.json]

A task is admitted when, with 95% intervals (stratified bootstrap over episodes, rliable, as
eval/report/ computes its cells):
- the privileged-state row (`stp bc --encoder state`) reaches >= STATE_SHARE (60%) of the expert's
  score: the interval's lower end, and
- state beats the blind row (`--encoder blind`) by >= MIN_GAP (30) normalised points: the lower end
  of the paired interval (pairs: same BC seed and episode seed).
Normalised points are success in % (MetaWorld, kitchen) or the DMControl score as a % of the
expert's return (`score=expert`; a record with the paper's return / 10 is refused here, its scale
is not the expert's). The expert's score is 100 for a normalised score; for success it is the
expert's success rate in the demo collection, which the record carries (`demos.expert_success_rate`,
from the demos' meta/stp_demos.json; for older records the file itself, while it exists), else 100,
marked assumed on the page. The random-init row (`random:ARCH`) is listed beside them when present.
Every task is listed, admitted or not, with the reason.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eval.collect import expert_success_rate
from eval.records import BCRecord, as_record
from eval.report import Run, collect_runs, estimate, read_records
from eval.report.runs import demos_id
from stp.errors import ConfigError

STATE_SHARE = 0.6
MIN_GAP = 30.0
ROWS = ("state", "blind", "random")


@dataclass
class Estimate:
    mean: float
    low: float
    high: float
    episodes: int

    def text(self) -> str:
        return f"{self.mean:.1f} [{self.low:.1f}, {self.high:.1f}]"


@dataclass
class TaskGate:
    suite: str
    task: str
    expert: float  # the expert's score in normalised points
    expert_assumed: bool = False  # no success rate recorded (nor its demo folder left): 100 assumed, and said
    demos: str = ""  # the demo set (its folder): rows are compared on one demo set only
    rows: dict[str, Estimate] = field(default_factory=dict)  # state / blind / random
    gap: Estimate | None = None  # state - blind, paired
    admitted: bool = False
    reasons: list[str] = field(default_factory=list)


def row_kind(run: Run) -> str | None:
    """'state', 'blind', 'random' (a random-init encoder) or None for any other encoder."""
    encoder = run.evaluations[0].encoder
    if encoder.get("control") in ("state", "blind"):
        return encoder["control"]
    return "random" if encoder.get("path") is None and not encoder.get("control") and run.row[1] == "frozen" else None


def expert_score(record: BCRecord) -> float | None:
    """The expert's score in the record's normalised points (see the module docstring); None when unknown."""
    if record.metric == "score":
        if record.score_kind != "expert":
            raise ConfigError(f"{record.suite}/{record.task}: score {record.score_kind or 'return/10'!r} is not "
                             "normalised by the expert's return; calibrate with the protocol's score=expert")
        return 100.0
    demos = record.demos or {}
    rate = demos.get("expert_success_rate")
    if rate is None and demos.get("root"):  # a record from before stp bc kept it: the demo folder, if still there
        rate = expert_success_rate(Path(demos["root"]), record.task)
    return None if rate is None else 100.0 * float(rate)


def _pooled(runs: Sequence[Run]) -> dict[tuple[int, int], float]:
    """(BC seed, episode seed) -> outcome of the final evaluations."""
    out = {}
    for run in runs:
        for episode, value in (run.outcomes("last") or {}).items():
            out[(run.seed, episode)] = value
    return out


def gate_task(suite: str, task: str, runs: dict[str, list[Run]], expert: float | None, demos: str = "") -> TaskGate:
    """The gate of one task and demo set; `expert` None (its success rate unknown) assumes 100 and says so."""
    gate = TaskGate(suite, task, 100.0 if expert is None else expert, demos=demos, expert_assumed=expert is None)
    pooled = {kind: _pooled(runs.get(kind, [])) for kind in ROWS}
    for kind in ROWS:
        if pooled[kind]:
            values = np.array(list(pooled[kind].values()))
            gate.rows[kind] = Estimate(*estimate([values], lambda c: float(np.mean(c[0]))), len(values))
    missing = [f"no {kind} row" for kind in ("state", "blind") if kind not in gate.rows]
    if missing:
        gate.reasons += missing
        return gate
    if expert is None:
        gate.reasons.append("the expert's success rate is not recorded (demos.expert_success_rate) and its demo "
                            "folder is gone: 100 assumed")
    pairs = sorted(set(pooled["state"]) & set(pooled["blind"]))
    if not pairs:
        gate.reasons.append("state and blind share no (BC seed, episode seed) pair")
        return gate
    differences = np.array([pooled["state"][p] - pooled["blind"][p] for p in pairs])
    gate.gap = Estimate(*estimate([differences], lambda c: float(np.mean(c[0]))), len(pairs))
    state, need = gate.rows["state"], STATE_SHARE * gate.expert
    state_ok, gap_ok = state.low >= need, gate.gap.low >= MIN_GAP
    gate.reasons.append(f"state {'reaches' if state_ok else 'misses'} {STATE_SHARE:.0%} of the expert ({need:.1f}): "
                        f"lower end {state.low:.1f}")
    gate.reasons.append(f"state - blind {'>=' if gap_ok else '<'} {MIN_GAP:.0f} points: lower end {gate.gap.low:.1f}")
    gate.admitted = state_ok and gap_ok
    return gate


def calibrate(records: Sequence[BCRecord | dict[str, Any]]) -> list[TaskGate]:
    """One TaskGate per (suite, task, demo set) of the records, in record order."""
    records = [as_record(r) for r in records]
    runs, _ = collect_runs(records)
    grouped: dict[tuple[str, str, str], dict[str, list[Run]]] = {}
    experts: dict[tuple[str, str, str], float | None] = {}
    for run in runs:
        kind = row_kind(run)
        key = (run.suite, run.task, run.demos)  # the dataset's fingerprint (eval.report.demos_id), as the report pairs
        grouped.setdefault(key, {})
        if kind is not None:
            grouped[key].setdefault(kind, []).append(run)
            if kind == "state":
                experts[key] = expert_score(run.evaluations[-1])
    labels = {(r.suite, r.task, demos_id(r)): _demo_label(r) for r in records}
    order = list(dict.fromkeys((r.suite, r.task, demos_id(r)) for r in records))
    return [gate_task(key[0], key[1], grouped[key], experts.get(key), demos=labels[key]) for key in order if key in grouped]


def _demo_label(record: BCRecord) -> str:
    """How the page names a demo set: its dataset's folder and parent (e.g. dmcontrol-mlp/reacher-hard), else its hash."""
    demos = record.demos or {}
    root = Path(str(demos.get("root") or ""))
    return f"{root.parent.name}/{root.name}" if root.name else str(demos.get("hash", ""))


def markdown(gates: Sequence[TaskGate]) -> str:
    lines = [f"Gate: state >= {STATE_SHARE:.0%} of the expert and state - blind >= {MIN_GAP:.0f} normalised points, "
             "both at the lower end of a 95% interval (final evaluations, episodes pooled over BC seeds).", "",
             "| suite | task | demos | expert | state | blind | random-init | state - blind (paired) | admitted | why |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for g in gates:
        cells = [g.rows[k].text() if k in g.rows else "-" for k in ROWS]
        lines.append(f"| {g.suite} | {g.task} | {g.demos} | {g.expert:.0f}{' (assumed)' if g.expert_assumed else ''} | {' | '.join(cells)} | {g.gap.text() if g.gap else '-'} | "
                     f"{'yes' if g.admitted else 'no'} | {'; '.join(g.reasons)} |")
    by_suite: dict[str, list[TaskGate]] = {}
    for g in gates:
        by_suite.setdefault(g.suite, []).append(g)
    lines.append("")
    for suite, items in by_suite.items():
        admitted = [f"{g.task} ({g.demos})" for g in items if g.admitted]
        lines.append(f"- {suite}: {len(admitted)} of {len(items)} task x demo sets admitted"
                     f"{': ' + ', '.join(admitted) if admitted else ''}")
    return "\n".join(lines)


STP_COMMANDS = {"calibrate": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """Admit the tasks where a privileged-state policy succeeds and a blind one does not (the calibration gate)."""
    parser.add_argument("results", nargs="+", help="BC results JSONL files (or run folders) of the state, blind and random-init rows")
    parser.add_argument("--out", default="", help="write the markdown table here too")
    parser.add_argument("--json", default="", help="write the gate per task as JSON")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from stp.io import write_text_atomic

    gates = calibrate(read_records(args.results))
    text = markdown(gates)
    print(text)
    for path, content in ((args.out, text + "\n"), (args.json, json.dumps([asdict(g) for g in gates], indent=1))):
        if path:
            write_text_atomic(Path(path), content)
    return 0
