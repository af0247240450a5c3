"""The deterministic DMControl expert (eval/experts/distill.py): DAgger on the real planner, a tiny run."""

import json

import numpy as np

from eval.experts.distill import DistillConfig, distill
from eval.suites.experts.mlp import MLPExpert, load_mlp
from eval.suites import get_suite


def test_distilled_expert_is_a_deterministic_function_of_the_state(tmp_path):
    config = DistillConfig(task="reacher-hard", horizon=6, first_episodes=2, rounds=1, episodes=1, label_seeds=2,
                           eval_episodes=1, hidden=32, epochs=5)
    summary = distill(config, tmp_path / "mlp")
    assert [r["labels"] for r in summary["rounds"]] == [12, 18]  # 2 planner episodes, then 1 DAgger episode
    assert [r["driver"] for r in summary["rounds"]] == ["planners", "mlp"]
    assert summary["rounds"][0]["label_spread"] > 0  # two planner seeds disagree: the noise the MLP averages out
    assert json.loads((tmp_path / "mlp" / "summary.json").read_text())["architecture"]["hidden"] == 32
    expert = MLPExpert(load_mlp(tmp_path / "mlp"))
    with get_suite("dmcontrol").make_env("reacher-hard", cameras=(), image_size=0) as env:
        observation = env.reset(7)
        expert.reset(7)
        first = expert.act(observation)
        expert.reset(8)  # no hidden state, no noise: the same state gives the same action
        assert np.array_equal(first, expert.act(observation)) and first.shape == (2,) and np.all(np.abs(first) <= 1)
