"""`stp report` against a table computed by hand."""

import json

import numpy as np
import pytest

from eval.report import bootstrap_mean, build_table, collect_runs, read_records
from stp.cli import main


def record(encoder, task, seed, epoch, value, final=False, suite="metaworld", mode="frozen"):
    return {"run_id": f"{encoder}-{suite}-{task}-{seed}-{mode}", "encoder": {"name": encoder, "path": None, "hash": "x"},
            "mode": mode, "suite": suite, "task": task, "seed": seed, "epoch": epoch, "final": final,
            "metric": "success", "value": value}


def write(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


def test_report_reproduces_hand_computed_table(tmp_path, capsys):
    # encoder A, metaworld: task t1 seeds 100 (evals 40 -> 80 -> 60) and 200 (100 -> 100 -> 100)
    #   best: t1 = (80 + 100) / 2 = 90, last: t1 = (60 + 100) / 2 = 80
    #   task t2: both seeds 20 (one evaluation) -> best = last = 20 with a zero-width interval
    #   suite average best = (90 + 20) / 2 = 55, last = (80 + 20) / 2 = 50
    # encoder A, dmcontrol: one task, seeds 50 and 70 -> 60; WA best = (90 + 20 + 60) / 3 = 56.67
    a = [record("A", "t1", 100, e, v) for e, v in [(5, 40.0), (10, 80.0)]] + [record("A", "t1", 100, 15, 60.0, final=True)]
    a += [record("A", "t1", 200, e, 100.0, final=(e == 15)) for e in (5, 10, 15)]
    a += [record("A", "t2", s, 15, 20.0, final=True) for s in (100, 200)]
    a += [record("A", "walker-walk", 100, 15, 50.0, True, "dmcontrol"), record("A", "walker-walk", 200, 15, 70.0, True, "dmcontrol")]
    # encoder B in a second file, plus an incomplete run that must not count, and a duplicate (rerun) line.
    b = [record("B", "t1", 100, 15, 10.0, final=True), record("B", "t1", 100, 15, 30.0, final=True)]
    b += [record("B", "t2", 100, 5, 99.0)]
    first, second = write(tmp_path / "a.jsonl", a), write(tmp_path / "b.jsonl", b)

    assert main(["report", str(first), str(second), "--out", str(tmp_path / "report")]) == 0
    text = capsys.readouterr().out
    md = (tmp_path / "report" / "report.md").read_text()
    assert md in text
    # Summary (best): A metaworld 55.0, dmcontrol 60.0, WA 56.7; B metaworld only t1 (30.0, rerun wins).
    # Two seeds a < b give the interval [a, b]; the suite mean (t1 + t2) / 2 resamples to {50, 55, 60}.
    assert "| encoder | metaworld | dmcontrol | WA |" in md
    assert "| A | 55.0 [50.0, 60.0] | 60.0 [50.0, 70.0] | 56.7 [50.0, 63.3] |" in md
    assert "| B | 30.0 [30.0, 30.0] (1/2 tasks) | - | 30.0 [30.0, 30.0] (1/3 tasks) |" in md
    # Last evaluation: metaworld (80 + 20) / 2 = 50, WA (80 + 20 + 60) / 3 = 53.3.
    assert "| A | 50.0 [40.0, 60.0] | 60.0 [50.0, 70.0] | 53.3 [43.3, 63.3] |" in md
    # Per-task rows, best then last.
    assert "| A | 90.0 [80.0, 100.0] | 20.0 [20.0, 20.0] | 55.0 [50.0, 60.0] | 2 |" in md
    assert "| A | 80.0 [60.0, 100.0] | 20.0 [20.0, 20.0] | 50.0 [40.0, 60.0] | 2 |" in md
    assert "Incomplete runs not counted: 1 (B-metaworld-t2-100-frozen)" in md
    for name in ("best.png", "last.png"):
        png = (tmp_path / "report" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_bootstrap_interval_matches_resampling_by_hand():
    values = np.array([0.0, 0.0, 0.0, 0.0, 100.0])
    mean, low, high = bootstrap_mean([values], samples=20_000, seed=3)
    assert mean == 20.0
    # A resample's mean is 20 X with X ~ Binomial(5, 0.2): P(X = 0) = 0.33 > 2.5%, so the low end is 0;
    # P(X <= 2) = 0.942 < 97.5% <= P(X <= 3) = 0.993, so the high end is 60.
    assert (low, high) == (0.0, 60.0)
    runs = collect_runs([record("A", "t", s, 1, v, True) for s, v in zip(range(5), values)])
    table = build_table(runs, "last")
    assert table.task_cells[("A", "metaworld", "t")].seeds == 5


def test_bad_lines_name_the_file_and_line(tmp_path):
    path = tmp_path / "r.jsonl"
    path.write_text(json.dumps(record("A", "t", 1, 1, 1.0)) + "\n{not json\n")
    with pytest.raises(ValueError, match=r"r.jsonl:2: not valid JSON"):
        read_records([path])
    path.write_text('{"run_id": "x"}\n')
    with pytest.raises(ValueError, match=r"r.jsonl:1: record lacks field"):
        read_records([path])
