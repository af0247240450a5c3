"""The calibration gate (eval/calibration.py) on records of the state, blind and random-init rows."""

import json

import pytest

from eval.calibration import MIN_GAP, calibrate, expert_score, markdown
from eval.records import BCRecord
from stp.errors import ConfigError


def _records(kind, task, outcomes, suite="metaworld", seeds=(100, 200), expert_rate=1.0):
    """Final BC records of one row as `stp bc` writes them: one per BC seed, per-episode outcomes."""
    encoder = {"state": {"name": "state (control)", "hash": "s" * 16, "path": None, "control": "state"},
               "blind": {"name": "blind (control)", "hash": "b" * 16, "path": None, "control": "blind"},
               "random": {"name": "random-init vit_tiny_patch16", "hash": "r" * 16, "path": None},
               "stp": {"name": "stp", "hash": "t" * 16, "path": "/ckpt"}}[kind]
    records = []
    for seed in seeds:
        episodes = [[seed + i, float(v), float(v), 0.0] if suite != "dmcontrol" else [seed + i, 0.0, 0.0, float(v)]
                    for i, v in enumerate(outcomes)]
        record = {"run_id": f"{kind}-{task}-{seed}", "encoder": encoder, "mode": "frozen", "suite": suite, "task": task,
                  "seed": seed, "epoch": 10, "final": True, "profile": "cpu", "protocol": {},
                  "demos": {"hash": "d"} if expert_rate is None else {"hash": "d", "expert_success_rate": expert_rate},
                  "episode_results": episodes, "metric": "score" if suite == "dmcontrol" else "success"}
        if suite == "dmcontrol":
            record.update(score_kind="expert", expert_return=200.0)
        record["value"] = sum(e[1] if suite != "dmcontrol" else e[3] / 2 for e in episodes) / len(episodes) * (
            100 if suite != "dmcontrol" else 1)
        records.append(record)
    return records


def test_gate_admits_only_tasks_with_a_strong_state_row_and_a_weak_blind_one():
    ten = 10
    records = (_records("state", "easy", [1] * ten) + _records("blind", "easy", [0] * ten) + _records("random", "easy", [0, 1] * 5)
               + _records("state", "blind-solves", [1] * ten) + _records("blind", "blind-solves", [1] * 8 + [0] * 2)
               + _records("state", "too-hard", [1, 0, 0, 0, 0] * 2) + _records("blind", "too-hard", [0] * ten)
               + _records("state", "no-blind", [1] * ten) + _records("stp", "no-blind", [1] * ten))
    gates = {g.task: g for g in calibrate(records)}
    assert list(gates) == ["easy", "blind-solves", "too-hard", "no-blind"]
    easy = gates["easy"]
    assert easy.admitted and easy.rows["state"].mean == 100 and easy.rows["blind"].mean == 0
    assert easy.gap.mean == 100 and easy.gap.episodes == 20 and easy.rows["random"].mean == 50
    assert not gates["blind-solves"].admitted and gates["blind-solves"].gap.low < MIN_GAP
    assert "state - blind < 30 points" in "; ".join(gates["blind-solves"].reasons)
    assert not gates["too-hard"].admitted and "misses 60% of the expert" in gates["too-hard"].reasons[0]
    assert not gates["no-blind"].admitted and gates["no-blind"].reasons == ["no blind row"]
    page = markdown(list(gates.values()))
    assert "| metaworld | easy | d | 100 | 100.0 [100.0, 100.0] | 0.0 [0.0, 0.0] | 50.0 [" in page
    assert "- metaworld: 1 of 4 task x demo sets admitted: easy (d)" in page


def test_dmcontrol_points_are_percent_of_the_experts_return(tmp_path):
    # returns 160 of the expert's 200 = 80 points; blind 20 of 200 = 10 points
    records = _records("state", "walker-walk", [160] * 6, "dmcontrol") + _records("blind", "walker-walk", [20] * 6, "dmcontrol")
    (gate,) = calibrate(records)
    assert gate.rows["state"].mean == pytest.approx(80) and gate.gap.mean == pytest.approx(70) and gate.admitted
    paper = BCRecord.from_json(dict(records[0], score_kind="return/10"))
    with pytest.raises(ConfigError, match="not normalised by the expert's return"):
        expert_score(paper)
    # success suites: the expert's success rate from the demos' collection summary
    meta = tmp_path / "meta"
    meta.mkdir()
    (meta / "stp_demos.json").write_text(json.dumps({"tasks": {"hammer": {"expert_success_rate": 0.8}}}))
    hammer = BCRecord(run_id="r", encoder={"hash": "h"}, suite="metaworld", task="hammer", seed=100, epoch=1, value=0.0,
                      metric="success", demos={"root": str(tmp_path)})
    assert expert_score(hammer) == pytest.approx(80)
    # the record's own copy wins, and needs no demo folder
    carried = BCRecord(run_id="r", encoder={"hash": "h"}, suite="metaworld", task="hammer", seed=100, epoch=1, value=0.0,
                       metric="success", demos={"root": str(tmp_path / "gone"), "expert_success_rate": 0.9})
    assert expert_score(carried) == pytest.approx(90)


def test_an_unknown_expert_success_rate_is_assumed_100_and_said():
    records = _records("state", "t", [1] * 10, expert_rate=None) + _records("blind", "t", [0] * 10, expert_rate=None)
    (gate,) = calibrate(records)
    assert gate.expert == 100 and gate.expert_assumed and gate.admitted
    assert "success rate is not recorded" in gate.reasons[0]
    assert "| metaworld | t | d | 100 (assumed) |" in markdown([gate])
    (known,) = calibrate(_records("state", "t", [1] * 10, expert_rate=0.5) + _records("blind", "t", [0] * 10, expert_rate=0.5))
    assert known.expert == 50 and not known.expert_assumed
