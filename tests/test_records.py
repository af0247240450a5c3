"""eval/records.py: the BC record's schema, writer and reader (both on-disk layouts)."""

from __future__ import annotations

import dataclasses
import glob
import json

import pytest

from eval.records import BCRecord, Episode, load_records, read_records, write_record
from eval.suites.base import get_suite
from stp.errors import DataError


def _record(**changes) -> BCRecord:
    fields = dict(run_id="r1", encoder={"name": "a", "path": None, "hash": "abc123"}, suite="dmcontrol", task="reacher-hard",
                  seed=100, epoch=2, value=41.5, final=True, metric="score", return_=415.0,
                  episode_results=[Episode(100, False, True, 400.0, 40.0), Episode(101, False, False, 430.0, 43.0)])
    return BCRecord(**{**fields, **changes})


def test_a_record_round_trips_with_named_episodes(tmp_path):
    path = tmp_path / "results.jsonl"
    record = _record(extra={"future_key": [1, 2]})
    write_record(path, record)
    data = json.loads(path.read_text())
    assert data["episode_results"][0] == {"seed": 100, "success": False, "success_any": True, "return": 400.0, "value": 40.0}
    assert data["return"] == 415.0 and "return_" not in data and data["future_key"] == [1, 2]
    assert "lr" not in data  # unset fields are left out, not written as null
    assert read_records([tmp_path]) == load_records(path) == [record]
    assert record.outcomes == {100: 40.0, 101: 43.0}


def test_layout1_rows_read_as_named_episodes_with_the_scale_they_were_written_with(tmp_path):
    rows = {"run_id": "r", "encoder": {"hash": "h"}, "suite": "dmcontrol", "task": "t", "seed": 1, "epoch": 1, "value": 2.0,
            "metric": "score", "episode_results": [[1, False, False, 12.0], [2, True, True, 28.0]]}
    record = BCRecord.from_json(rows)
    assert record.episode_results == [Episode(1, False, False, 12.0, 1.2), Episode(2, True, True, 28.0, 2.8)]
    success = BCRecord.from_json({**rows, "metric": "success"})
    assert success.outcomes == {1: 0.0, 2: 100.0}
    # The scale of layout 1 is the protocol's score "return/10" (the default; DMControl's cpu profile now scores by the expert).
    paper = dataclasses.replace(get_suite("dmcontrol").protocol("cpu"), score="return/10")
    assert paper.normalised_score("reacher-hard", 28.0) == record.episode_results[1].value
    expert = BCRecord.from_json({**rows, "score_kind": "expert", "expert_return": 40.0})
    assert expert.outcomes == {1: 30.0, 2: 70.0}  # 100 x return / the expert's return


def test_the_reader_names_file_line_and_field(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text(json.dumps(_record().to_json()) + "\n" + json.dumps({"run_id": "x", "encoder": {"hash": "h"}}) + "\n")
    with pytest.raises(DataError, match=r"results.jsonl:2: record lacks field\(s\) \['suite', 'task'"):
        read_records([path])
    assert len(load_records(path)) == 1  # resuming skips what is not a record
    path.write_text("{not json\n{}\n")
    with pytest.raises(DataError, match="results.jsonl:1: not valid JSON"):
        read_records([path])
    with pytest.raises(DataError, match="not found"):
        read_records([tmp_path / "missing.jsonl"])


def test_every_committed_record_reads():
    paths = sorted(glob.glob("docs/results-cpu/bc/*/*/results.jsonl"))
    assert paths
    records = read_records(paths)
    assert records and all(r.episode_results for r in records)
    for record in records:
        expected = [e.value for e in record.episode_results]
        assert record.value == pytest.approx(sum(expected) / len(expected), abs=1e-3)
