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


def test_results_do_not_depend_on_the_workers(pool):
    """All episodes at once, batches fixed by (episodes, max_envs, groups): the envs in this process, in
    one worker or spread over two give bit-identical episodes (5 seeds: groups of 3 and 2)."""
    seeds = episode_seeds(300, 5)
    remote = pool.evaluate(agent(), seeds, horizon=8)
    with EnvPool(SPEC, num_workers=0) as local_pool:
        assert local_pool.evaluate(agent(), seeds, horizon=8) == remote
        assert pool.schedule(5) == local_pool.schedule(5)
    with EnvPool(SPEC, num_workers=1) as one:
        assert one.evaluate(agent(), seeds, horizon=8) == remote
    assert [r.seed for r in remote] == seeds and len({r.episode_return for r in remote}) == 5


def test_fewer_env_slots_than_episodes():
    """3 slots for 5 episodes: a finished slot takes the next seed; reruns and worker counts agree bit for bit,
    and the episodes match the all-at-once run up to float rounding (other batches)."""
    seeds = episode_seeds(100, 5)
    with EnvPool(SPEC, num_workers=2, max_envs=3) as small:
        first = small.evaluate(agent(), seeds, horizon=6)
        assert small.evaluate(agent(), seeds, horizon=6) == first
        assert small.schedule(5)["envs"] == 3
    with EnvPool(SPEC, num_workers=0, max_envs=3) as local_pool:
        assert local_pool.evaluate(agent(), seeds, horizon=6) == first
    with EnvPool(SPEC, num_workers=0) as wide:
        every = wide.evaluate(agent(), seeds, horizon=6)
    assert [r.seed for r in first] == seeds and all(r.length == 6 for r in first)
    for a, b in zip(first, every):
        assert a.seed == b.seed and a.episode_return == pytest.approx(b.episode_return, rel=1e-4)


def test_recorded_episodes_keep_the_results(pool):
    seeds = episode_seeds(100, 3)
    plain = pool.evaluate(agent(), seeds, horizon=5)
    recorded = pool.evaluate(agent(), seeds, horizon=5, record_episodes=2)
    assert recorded == plain  # frames are not compared; every metric is
    assert [r.frames is None for r in recorded] == [False, False, True]
    frames = recorded[0].frames["top_cap2"]
    assert frames.shape == (6, 64, 64, 3) and frames.dtype == np.uint8  # the reset frame + 5 steps
    assert not np.array_equal(frames[0], frames[-1])  # the arm moved
    assert "frames" not in summarize(recorded, "success")["episodes_detail"][0]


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
