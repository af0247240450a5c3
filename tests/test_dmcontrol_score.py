"""The DMControl calibration pieces: the expert-normalised score and demo filtering by the expert's return."""

import json

import numpy as np
import pytest

from eval.bc import BCConfig, run_bc
from eval.collect import collect_demos
from eval.episode import rollout_expert
from eval.suites import SuiteProtocol, get_suite
from stp.config import load_config
from stp.data.lerobot import open_dataset
from stp.errors import ConfigError, DataError

TASK = "walker-stand"  # its return over a few steps varies with the random initial pose
HORIZON = 6


def _protocol(*overrides):
    base = ["cameras=[\"0\"]", "image_size=16", "encoder_image_size=16", f"horizon={HORIZON}", "num_demos=2",
            "episodes=2", "bc_epochs=1", "bc_eval_every=1", "seeds=[100]", "demo_expert=planner"]
    return load_config(SuiteProtocol, "suites/dmcontrol/cpu", base + list(overrides))


def _returns(seeds):
    suite = get_suite("dmcontrol")
    with suite.make_env(TASK, cameras=(), image_size=0) as env:
        expert = suite.make_expert(env, expert="planner")
        return {seed: rollout_expert(env, expert, seed, HORIZON, record=False)[1]["return"] for seed in seeds}


@pytest.fixture(scope="module")
def filtered(tmp_path_factory):
    """Demos kept at >= 90% of an expert return set between the episodes' returns: some seeds must be dropped."""
    seeds = list(range(100_000, 100_008))
    returns = _returns(seeds)
    expert = sorted(returns.values())[-2] / 0.9 * (1 - 1e-9)  # exactly two episodes reach 90% of it
    protocol = _protocol("demo_min_fraction=0.9", f"expert_returns.{TASK}={expert}", "score=expert")
    root = tmp_path_factory.mktemp("dmc") / TASK
    summary = collect_demos("dmcontrol", TASK, root, num_episodes=2, protocol=protocol, max_attempts=8, progress=False)
    return root, summary, returns, expert, protocol


def test_demos_keep_only_episodes_near_the_experts_return(filtered):
    root, summary, returns, expert, _ = filtered
    wanted = [s for s in sorted(returns) if returns[s] >= 0.9 * expert][:2]
    assert len(wanted) == 2 and wanted[-1] > 100_001  # some earlier seeds fall short
    info = summary["tasks"][TASK]
    assert info["seeds"] == wanted  # the first two seeds that reach 90%, every earlier one dropped
    seeds = open_dataset(root).hf_dataset.with_format("numpy")["episode_seed"]
    assert sorted(set(np.asarray(seeds).reshape(-1).tolist())) == wanted
    assert [list(x) for x in summary["spec"]["min_returns"]] == [[TASK, pytest.approx(0.9 * expert)]]


def test_demo_filtering_needs_the_protocols_horizon_and_expert_return(tmp_path, caplog):
    # Another horizon: the expert's return is not known over it, the suite's success signal decides (90% of the
    # reference expert's 1000-step return: out of reach in 7 steps, even with an expert return of 1.0 given).
    with pytest.raises(DataError, match="kept no episode"):
        collect_demos("dmcontrol", TASK, tmp_path / "a", num_episodes=1, horizon=HORIZON + 1, progress=False, max_attempts=1,
                      protocol=_protocol("demo_min_fraction=0.9", f"expert_returns.{TASK}=1.0"))
    assert "kept by the suite's success signal" in caplog.text
    with pytest.raises(ConfigError, match="no expert_returns entry for task 'walker-stand'"):
        collect_demos("dmcontrol", TASK, tmp_path / "b", num_episodes=1, progress=False, protocol=_protocol("demo_min_fraction=0.9", "expert_returns={}"))


def test_scores_are_a_percentage_of_the_experts_return(filtered, tmp_path):
    root, _, _, expert, protocol = filtered
    protocol_file = tmp_path / "protocol.yaml"
    from stp.config import save_config

    save_config(protocol, protocol_file)
    out = tmp_path / "bc"
    run_bc(BCConfig(encoder="state", demos=str(root), suite="dmcontrol", out=str(out), protocol_file=str(protocol_file),
                    tasks=(TASK,), workers=0, progress=False))
    record = json.loads((out / "results.jsonl").read_text().splitlines()[-1])
    assert record["score_kind"] == "expert" and record["expert_return"] == pytest.approx(expert)
    assert record["score"] == pytest.approx(100 * record["return"] / expert) and record["value"] == record["score"]
    paper = load_config(SuiteProtocol, "suites/dmcontrol/gpu")
    assert paper.score == "return/10" and paper.normalised_score(TASK, 918.0) == pytest.approx(91.8)
    cpu = load_config(SuiteProtocol, "suites/dmcontrol/cpu")  # the CPU profile: % of the expert over 250 steps
    assert (cpu.score, cpu.horizon, cpu.demo_min_fraction) == ("expert", 250, 0.7) and set(cpu.expert_returns) >= set(cpu.tasks)
