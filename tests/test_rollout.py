"""The seeded evaluation loop on the real MetaWorld simulator."""

import numpy as np
import pytest
import torch

from eval.policy import make_policy
from eval.rollout import EnvPool, EnvSpec, EpisodeResult, PolicyAgent, episode_seeds, summarize
from eval.suites.base import get_suite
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


def test_workers_encode_and_agree_with_the_main_process(pool):
    """A CPU encoder runs in the workers (each embeds the frames it rendered; the schedule says so). The envs in
    this process (the agent encodes) and one or two workers give the same episodes: bit for bit is not promised
    across worker counts (other encoder batches), so returns are compared to float rounding."""
    seeds = episode_seeds(300, 5)
    remote = pool.evaluate(agent(), seeds, horizon=8)
    assert pool.schedule(5)["encoder"] == "workers" and pool.schedule(5)["workers"] == 2
    with EnvPool(SPEC, num_workers=0) as local_pool:
        local = local_pool.evaluate(agent(), seeds, horizon=8)
        assert local_pool.schedule(5)["encoder"] == "main"
    with EnvPool(SPEC, num_workers=1) as one:
        single = one.evaluate(agent(), seeds, horizon=8)
    for other in (local, single):
        assert [r.seed for r in other] == seeds and [r.length for r in other] == [r.length for r in remote]
        for a, b in zip(remote, other):
            assert a.episode_return == pytest.approx(b.episode_return, rel=1e-4)
    assert [r.seed for r in remote] == seeds and len({r.episode_return for r in remote}) == 5


class _UnpicklableEncoder(torch.nn.Module):
    """A user encoder holding a lambda: it cannot be sent to the workers, so the main process encodes."""

    def __init__(self, encoder):
        super().__init__()
        self.inner, self.embed_dim, self.hook = encoder, encoder.embed_dim, lambda x: x

    def preprocess(self, frames):
        return self.inner.preprocess(frames)

    def forward(self, images):
        return self.hook(self.inner(images))


def test_an_encoder_that_cannot_be_pickled_is_run_in_the_main_process(pool):
    seeds = episode_seeds(100, 3)
    shipped = pool.evaluate(agent(), seeds, horizon=6)
    held = agent()
    held.encoder = _UnpicklableEncoder(held.encoder)
    kept = pool.evaluate(held, seeds, horizon=6)
    assert pool.schedule(3)["encoder"] == "main" and "encoder_batches" not in pool.schedule(3)
    for a, b in zip(shipped, kept):
        assert a.seed == b.seed and a.episode_return == pytest.approx(b.episode_return, rel=1e-4)
    pool.evaluate(agent(), seeds, horizon=2)
    assert pool.schedule(3)["encoder"] == "workers"


def test_a_frozen_encoder_is_sent_to_the_workers_once(pool, monkeypatch):
    """A frozen encoder is pickled for the workers once; one being fine-tuned at every evaluation (its weights change)."""
    import eval.rollout

    pickled = []
    dumps = eval.rollout.pickle.dumps
    monkeypatch.setattr(eval.rollout.pickle, "dumps", lambda obj: pickled.append(obj) or dumps(obj))
    seeds = episode_seeds(100, 2)
    frozen = agent()
    first = pool.evaluate(frozen, seeds, horizon=3)
    assert pool.evaluate(frozen, seeds, horizon=3) == first and len(pickled) == 1
    tuned = agent()
    tuned.encoder.requires_grad_(True)
    pool.evaluate(tuned, seeds, horizon=3)
    pool.evaluate(tuned, seeds, horizon=3)
    assert len(pickled) == 3 and pool.schedule(2)["encoder"] == "workers"


def test_fewer_env_slots_than_episodes():
    """3 slots for 5 episodes: a finished slot takes the next seed; reruns agree bit for bit, and the episodes
    match the envs-in-this-process run and the all-at-once run up to float rounding (other batches)."""
    seeds = episode_seeds(100, 5)
    with EnvPool(SPEC, num_workers=2, max_envs=3) as small:
        first = small.evaluate(agent(), seeds, horizon=6)
        assert small.evaluate(agent(), seeds, horizon=6) == first
        assert small.schedule(5)["envs"] == 3
    with EnvPool(SPEC, num_workers=0, max_envs=3) as local_pool:
        local = local_pool.evaluate(agent(), seeds, horizon=6)
        assert local_pool.evaluate(agent(), seeds, horizon=6) == local
    with EnvPool(SPEC, num_workers=0) as wide:
        every = wide.evaluate(agent(), seeds, horizon=6)
    assert [r.seed for r in first] == seeds and all(r.length == 6 for r in first)
    for other in (local, every):
        for a, b in zip(first, other):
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
    assert "frames" not in summarize(recorded, "success", lambda r: r / 10)["episodes_detail"][0]


def test_summary_metrics_by_hand():
    results = [EpisodeResult(1, True, True, 100.0, 5), EpisodeResult(2, False, True, 300.0, 5),
               EpisodeResult(3, False, False, 200.0, 4), EpisodeResult(4, True, True, 400.0, 5)]
    score = get_suite("dmcontrol").protocol("gpu").normalised_score  # return / 10
    summary = summarize(results, "success", lambda r: score("reacher-hard", r))
    assert summary["value"] == summary["success"] == 50.0 and summary["success_any"] == 75.0
    assert summary["return"] == 250.0 and summary["score"] == 25.0 and summary["episode_length"] == 4.75
    cpu = get_suite("dmcontrol").protocol("cpu")  # 100 x return / the expert's return over the same horizon
    expert = cpu.expert_returns["reacher-hard"]
    assert summarize(results, "success", lambda r: cpu.normalised_score("reacher-hard", r))["score"] == pytest.approx(100 * 250.0 / expert)
    assert [e["value"] for e in summary["episodes_detail"]] == [100.0, 0.0, 0.0, 100.0]
    by_score = summarize(results, "score", lambda r: score("reacher-hard", r))
    assert by_score["value"] == 25.0 and [e["value"] for e in by_score["episodes_detail"]] == [10.0, 30.0, 20.0, 40.0]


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
    assert np.isfinite(summarize(results, "score", lambda r: r / 10)["value"])
