"""The seeded evaluation loop on the real MetaWorld simulator."""

import numpy as np
import pytest
import torch

from eval.policy import make_policy
from eval.rollout import EnvPool, EnvSpec, EpisodeResult, PolicyAgent, episode_seeds, summarize
from stp.formats.random_init import random_encoder

SPEC = EnvSpec("metaworld", "drawer-open", ("top_cap2",), 64)


def agent(seed=0):
    """A random-init encoder and policy; the policy's outputs are made large so the arm really moves."""
    torch.manual_seed(seed)
    encoder = random_encoder("vit_tiny_patch16", 64, seed=seed)
    policy = make_policy("mlp3_relu", 3 * encoder.embed_dim + 4, 4)
    with torch.no_grad():
        policy.fc_layers[-1].weight.mul_(100.0)
    return PolicyAgent(encoder, policy, SPEC.cameras, history_window=3, use_proprio=True)


@pytest.fixture(scope="module")
def pool():
    with EnvPool(SPEC, num_workers=2) as pool:
        yield pool


def test_seeds_are_reproducible_and_scenes_differ(pool):
    assert pool.action_dim == 4
    seeds = episode_seeds(100, 3)
    assert seeds == [100, 101, 102]
    first = pool.evaluate(agent(), seeds, horizon=12)
    again = pool.evaluate(agent(), seeds, horizon=12)
    other = pool.evaluate(agent(), episode_seeds(200, 3), horizon=12)
    assert [r.seed for r in first] == seeds and all(r.length == 12 for r in first)
    assert first == again  # bit for bit: returns are compared as floats
    returns = [r.episode_return for r in first]
    assert len(set(returns)) == 3  # three different scenes
    assert not set(returns) & {r.episode_return for r in other}
    # A fresh pool (new worker processes) reproduces the run exactly.
    with EnvPool(SPEC, num_workers=2) as fresh:
        assert fresh.evaluate(agent(), seeds, horizon=12) == first


def test_in_process_env_gives_the_same_episodes(pool):
    with EnvPool(SPEC, num_workers=0) as local_pool:
        local = local_pool.evaluate(agent(), [100, 101], horizon=10)
    remote = pool.evaluate(agent(), [100, 101], horizon=10)
    # Batches of 1 vs 2 in the encoder: equal up to float rounding.
    for a, b in zip(local, remote):
        assert a.seed == b.seed and a.length == b.length
        assert a.episode_return == pytest.approx(b.episode_return, rel=1e-4)


def test_summary_metrics_by_hand():
    results = [EpisodeResult(1, True, True, 100.0, 5), EpisodeResult(2, False, True, 300.0, 5),
               EpisodeResult(3, False, False, 200.0, 4), EpisodeResult(4, True, True, 400.0, 5)]
    summary = summarize(results, "success")
    assert summary["value"] == summary["success"] == 50.0 and summary["success_any"] == 75.0
    assert summary["return"] == 250.0 and summary["score"] == 25.0 and summary["episode_length"] == 4.75
    assert summarize(results, "score")["value"] == 25.0


def test_worker_errors_surface_in_the_main_process():
    with pytest.raises(RuntimeError, match="(?s)env worker failed.*unknown MetaWorld task"):
        EnvPool(EnvSpec("metaworld", "no-such-task", ("top_cap2",), 64), num_workers=1)


@pytest.mark.slow
@pytest.mark.parametrize("suite, task, cameras", [("dmcontrol", "reacher-hard", ("0",)), ("kitchen", "microwave", ("left_cap", "right_cap"))])
def test_the_same_loop_runs_other_suites(suite, task, cameras):
    """No suite-specific branch: DMControl (no proprio, score) and Kitchen (two views) through the same pool."""
    encoder = random_encoder("vit_tiny_patch16", 64)
    with EnvPool(EnvSpec(suite, task, cameras, 64), num_workers=2) as pool:
        policy = make_policy("mlp3_relu", 3 * encoder.embed_dim * len(cameras), pool.action_dim)
        results = pool.evaluate(PolicyAgent(encoder, policy, cameras, 3, use_proprio=False), [100, 101], horizon=5)
    assert [r.seed for r in results] == [100, 101] and all(r.length == 5 for r in results)
    assert np.isfinite(summarize(results, "score")["value"])
