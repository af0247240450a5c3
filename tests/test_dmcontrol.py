"""DMControl suite and planning experts on the real simulator (dm_control 1.0.28, mujoco 3.3.0)."""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np
import pytest

from eval.suites.experts.dmcontrol_costs import DOMAIN_TASKS, TaskReward
from eval.suites.experts.planner import (
    PlannerConfig,
    PlanningExpert,
    SamplingPlanner,
    interpolation_matrix,
    load_experts_config,
)
from stp.errors import DataError
from eval.demos import rerender_dataset
from eval.suites import RenderConfig, get_suite
from eval.suites.dmcontrol import (
    TASKS,
    DMControlEnv,
    ReplayExpert,
    load_env,
    replay_episode,
    state_vector,
)
from stp.config import ConfigError
from stp.config import load_config
from stp.train import TrainConfig

EVAL_TASKS = ("finger-spin", "reacher-hard", "cheetah-run", "walker-stand", "walker-walk")


def physics_state(physics) -> np.ndarray:
    model, data = physics.model.ptr, physics.data.ptr
    state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return state


def test_suite_interface_and_protocols():
    suite = get_suite("dmcontrol")
    assert set(suite.evaluation_tasks) <= set(suite.available_tasks())
    assert "reacher-easy" in suite.available_tasks()
    # gpu: the paper's five; cpu: the three that pass the calibration gate, with scripted experts' demos
    assert suite.protocol("gpu").tasks == suite.evaluation_tasks
    cpu = suite.protocol("cpu")
    assert cpu.tasks == ("reacher-easy", "point_mass-easy", "cartpole-balance_sparse") and cpu.demo_expert == "scripted"
    assert set(cpu.tasks) <= set(cpu.expert_returns) and (cpu.seeds, cpu.episodes, cpu.num_demos) == ((100, 200, 300), 10, 100)
    held = suite.held_out_tasks()  # what a corpus leaves out: every task of an evaluated domain
    assert {"reacher-easy", "reacher-hard", "cartpole-swingup", "point_mass-hard", "walker-run"} <= held
    assert not {"pendulum-swingup", "hopper-hop", "fish-swim"} & held
    for profile in ("cpu", "gpu"):
        protocol = suite.protocol(profile)
        assert protocol.cameras == ("0",) and not protocol.use_proprio and protocol.metric == "score"
        assert protocol.history_window == 3
    # GPU: the paper's 1000-step episodes scored return / 10; CPU: 250 steps scored against the expert's return
    assert suite.protocol("gpu").horizon == 1000 and suite.protocol("gpu").score == "return/10"
    assert suite.protocol("cpu").horizon == 250 and suite.protocol("cpu").score == "expert"
    gpu = suite.protocol("gpu")
    assert (gpu.num_demos, gpu.seeds, gpu.episodes) == (100, (100, 200, 300), 25)
    assert (gpu.bc_epochs, gpu.bc_batch_size, gpu.bc_lr) == (100, 256, 1e-3)
    post = load_config(TrainConfig, "post_pretrain/dmcontrol_gpu")  # STP paper Table 5
    assert (post.epochs, post.effective_batch_size, post.data.frame_interval) == (50, 2048, 4)
    with pytest.raises(KeyError, match="unknown dmcontrol task"):
        suite.make_env("walker-fly")
    with pytest.raises(ValueError, match="camera 'nope' not found"):
        suite.make_env("walker-walk", cameras=("nope",), image_size=16)
    experts = load_experts_config()
    assert all(experts.task(task).num_samples >= 2 for task in DOMAIN_TASKS)  # the planner's tasks (not point_mass)
    with pytest.raises(ConfigError, match="walker_walk: num_knots"):
        load_experts_config(["walker_walk.num_knots=99"])
    with pytest.raises(ConfigError, match="knots"):
        load_experts_config(["walker_walk.knots=3"])


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_initial_state(task):
    """reset(seed) on a reused env equals a fresh env built with task_kwargs={'random': seed}."""
    with DMControlEnv(task, cameras=("0",), image_size=32) as env:
        first = env.reset(7)
        state_7 = physics_state(env.physics)
        model_7 = env.physics.model.ptr.geom_pos.copy()  # reacher moves its target per episode
        for _ in range(5):
            env.step(np.ones(env.action_dim))
        env.reset(8)
        state_8 = physics_state(env.physics)
        again = env.reset(7)
        np.testing.assert_array_equal(physics_state(env.physics), state_7)
        np.testing.assert_array_equal(env.physics.model.ptr.geom_pos, model_7)
        np.testing.assert_array_equal(again.state, first.state)
        np.testing.assert_array_equal(again.images["0"], first.images["0"])
    assert not np.array_equal(state_7, state_8)
    fresh = load_env(task, seed=7)
    time_step = fresh.reset()
    np.testing.assert_array_equal(physics_state(fresh.physics), state_7)
    np.testing.assert_array_equal(fresh.physics.model.ptr.geom_pos, model_7)
    np.testing.assert_array_equal(first.state, state_vector(task, time_step.observation))
    assert first.state.dtype == np.float32
    assert first.proprio.size == 0
    image = first.images["0"]
    assert image.shape == (32, 32, 3) and image.dtype == np.uint8 and image.std() > 0


def random_states(env: DMControlEnv, rng: np.random.Generator, count: int):
    """Physics states spread over each reward's range (some near the sparse rewards' regions)."""
    physics = env.physics
    model = physics.model.ptr
    for i in range(count):
        env.reset(int(rng.integers(1_000_000)))
        data = physics.data.ptr
        data.qpos[:] += rng.normal(0, 0.5, model.nq)
        data.qvel[:] = rng.normal(0, 1.0, model.nv) * 5.0
        if env.task.startswith("walker"):
            data.qpos[model.joint("rootz").qposadr[0]] = rng.uniform(-1.1, 0.3)
            data.qvel[model.joint("rootx").dofadr[0]] = rng.uniform(-1.0, 3.0)
        if env.task == "cheetah-run":
            data.qvel[model.joint("rootx").dofadr[0]] = rng.uniform(-5.0, 25.0)
        if env.task == "finger-spin":
            data.qvel[model.joint("hinge").dofadr[0]] = rng.uniform(-30.0, 10.0)
        physics.forward()
        if env.task.startswith("reacher") and i % 2 == 0:  # put the target next to the finger
            finger = physics.named.data.geom_xpos["finger", :2]
            model.geom("target").pos[:2] = finger + rng.normal(0, 0.02, 2)
            physics.forward()
        yield physics


@pytest.mark.parametrize("task", sorted(DOMAIN_TASKS))
def test_vectorised_reward_equals_env_reward(task):
    """TaskReward on a batch of (qpos, qvel, sensordata) equals dm_control's get_reward per state."""
    rng = np.random.default_rng(0)
    with DMControlEnv(task, cameras=(), image_size=0) as env:
        expected, computed = [], []
        for physics in random_states(env, rng, 40):
            data = physics.data.ptr
            expected.append(env.env.task.get_reward(physics))
            reward = TaskReward(task, physics.model.ptr)  # per state: reacher's target moved
            computed.append(reward(data.qpos[None].copy(), data.qvel[None].copy(), data.sensordata[None].copy())[0])
    expected, computed = np.asarray(expected, dtype=np.float64), np.asarray(computed)
    np.testing.assert_allclose(computed, expected, rtol=0, atol=1e-9)
    assert expected.std() > 0.05, f"{task}: the sampled states must cover several reward values"


@pytest.mark.parametrize("task", ["walker-walk", "cheetah-run", "finger-spin", "reacher-hard"])
def test_rollout_rewards_match_env_steps(task):
    """The planner's rollout + vectorised reward of an action sequence equals the env's rewards for it."""
    steps = 12
    with DMControlEnv(task, cameras=(), image_size=0) as env:
        env.reset(3)
        model = env.physics.model.ptr
        config = PlannerConfig(num_samples=2, horizon=steps, num_knots=steps)
        planner = SamplingPlanner(model, TaskReward(task, model), config, env.n_sub_steps, nthread=1)
        actions = np.random.default_rng(1).uniform(-1, 1, (steps, env.action_dim))
        planner.reward.planning_bonus = lambda qpos, qvel, sensors: 0.0  # compare the reward alone
        rewards, controls = planner.simulate(
            np.stack([actions, -actions]), env.physics_state(), env.physics.data.ptr.qacc_warmstart.copy()
        )
        np.testing.assert_allclose(controls[0], actions)
        env_rewards = [env.step(action)[1] for action in actions]
        planner.close()
    np.testing.assert_allclose(rewards[0], env_rewards, rtol=0, atol=1e-6)


def test_interpolation_and_shift():
    weights = interpolation_matrix(10, 4)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    knots = np.random.default_rng(0).normal(size=(4, 2))
    controls = weights @ knots
    np.testing.assert_allclose(controls[[0, 3, 6, 9]], knots)  # knots at t = 0, 3, 6, 9
    with DMControlEnv("reacher-hard", cameras=(), image_size=0) as env:
        model = env.physics.model.ptr
        planner = SamplingPlanner(model, TaskReward("reacher-hard", model), PlannerConfig(horizon=10, num_knots=4), 1, nthread=1)
        shifted = planner.weights @ (planner.shift_weights @ knots)
        # The shifted plan is the old plan one step later (end value held) wherever that is linear.
        np.testing.assert_allclose(shifted[[0, 3, 6, 9]], controls[[1, 4, 7, 9]])
        planner.close()


def run(env: DMControlEnv, policy, seed: int, steps: int) -> float:
    env.reset(seed)
    total = 0.0
    for _ in range(steps):
        _, reward, done, _ = env.step(policy())
        total += reward
        if done:
            break
    return total


@pytest.mark.parametrize("task", EVAL_TASKS)
def test_expert_beats_random_actions(task):
    """On a short horizon the planner (the task's configured settings) far outscores random actions.

    80 steps (1/12.5 of an episode; the cheetah is still accelerating): at least twice the random
    return plus 0.15 per step (measured: expert 17-80, random 0-28).
    """
    steps, seed = 80, 1
    with DMControlEnv(task, cameras=(), image_size=0) as env:
        rng = np.random.default_rng(0)
        random_return = run(env, lambda: rng.uniform(env.action_low, env.action_high), seed=seed, steps=steps)
        expert = get_suite("dmcontrol").make_expert(env)
        env.reset(seed)
        expert.reset(seed)
        expert_return = run_from_current(env, expert, steps)
        expert.close()
    assert expert_return >= 2.0 * random_return + 0.15 * steps, (task, expert_return, random_return)


def run_from_current(env: DMControlEnv, expert: PlanningExpert, steps: int) -> float:
    total = 0.0
    for _ in range(steps):
        _, reward, done, _ = env.step(expert.act())
        total += reward
        if done:
            break
    return total


@pytest.mark.parametrize("task", ["walker-walk", "finger-spin", "reacher-hard"])
def test_replay_reproduces_recorded_episode(task):
    """Recorded actions replayed from the recorded seed give the same states, rewards and frames."""
    steps = 25
    with DMControlEnv(task, cameras=("0",), image_size=24) as env:
        observation = env.reset(11)
        expert = PlanningExpert(env, action_noise=0.1, config=dataclasses.replace(load_experts_config().task(task), num_samples=8), nthread=1)
        expert.reset(11)
        actions, states, rewards, frames = [], [], [], []
        for _ in range(steps):
            action = expert.act(observation)
            actions.append(action), states.append(observation.state), frames.append(observation.images["0"])
            observation, reward, _, _ = env.step(action)
            rewards.append(reward)
        expert.close()
    replay = replay_episode(task, 11, np.asarray(actions), cameras=("0",), image_size=24)
    np.testing.assert_array_equal(replay["state"], np.stack(states))
    np.testing.assert_array_equal(replay["reward"], np.asarray(rewards, dtype=np.float32))
    np.testing.assert_array_equal(replay["image.0"], np.stack(frames))
    bigger = replay_episode(task, 11, np.asarray(actions), cameras=("0",), image_size=40)  # re-rendered, not re-planned
    assert bigger["image.0"].shape == (steps, 40, 40, 3)
    np.testing.assert_array_equal(bigger["state"], np.stack(states))


@pytest.mark.slow
def test_demos_through_generic_collection_and_replay_from_dataset(tmp_path):
    """`stp demos --suite dmcontrol` (eval/demos.py) writes a LeRobot dataset; its actions replayed
    from its episode seeds reproduce its recorded states and frames."""
    from eval.collect import collect_demos
    from stp.data.lerobot import open_dataset

    root = tmp_path / "reacher"
    summary = collect_demos(
        "dmcontrol", ["reacher-hard"], root, num_episodes=2, base_seed=3, image_size=32, horizon=40,
        keep_failed=True, workers=1, progress=False,
    )
    assert summary["tasks"]["reacher-hard"]["kept"] == 2
    dataset = open_dataset(root)
    assert dataset.fps == 50 and "observation.images.0" in dataset.features
    rows = [dataset.hf_dataset[i] for i in range(len(dataset.hf_dataset))]
    for seed in (3, 4):
        indices = [i for i, row in enumerate(rows) if int(np.asarray(row["episode_seed"]).reshape(-1)[0]) == seed]
        episode = [rows[i] for i in indices]
        assert len(episode) == 40
        actions = np.stack([np.asarray(row["action"]) for row in episode])
        replay = replay_episode("reacher-hard", seed, actions, cameras=("0",), image_size=32)
        np.testing.assert_array_equal(replay["state"], np.stack([np.asarray(row["observation.environment_state"]) for row in episode]))
        np.testing.assert_allclose(replay["reward"], np.stack([np.asarray(row["next.reward"]).reshape(-1)[0] for row in episode]))
        for t in (0, len(indices) - 1):
            frame = dataset[indices[t]]["observation.images.0"]  # (3, H, W) float in [0, 1]
            np.testing.assert_allclose(frame.permute(1, 2, 0).numpy(), replay["image.0"][t] / 255.0, atol=1e-6)
    # The whole dataset re-rendered at another size by replay (no planning): same episodes and states.
    with DMControlEnv("reacher-hard", cameras=(), image_size=0) as env:
        replayer = get_suite("dmcontrol").make_expert(env, replay_from=str(root))
        assert isinstance(replayer, ReplayExpert)
        observation = env.reset(4)
        replayer.reset(4)
        np.testing.assert_array_equal(replayer.act(observation), np.asarray(episode[0]["action"]))  # seed 4's first
    rerendered = rerender_dataset(root, tmp_path / "reacher48", image_size=48)
    assert rerendered["tasks"]["reacher-hard"]["seeds"] == [3, 4]
    again = open_dataset(tmp_path / "reacher48")
    assert tuple(again.features["observation.images.0"]["shape"]) == (48, 48, 3)
    columns = ["observation.environment_state", "action", "episode_seed"]
    old, new = (d.hf_dataset.select_columns(columns).with_format("numpy") for d in (dataset, again))
    for column in columns:
        np.testing.assert_array_equal(np.stack(new[column]), np.stack(old[column]))
    # `stp bc --suite dmcontrol` trains and evaluates through the shared BC code (a random encoder).
    from stp.cli import main

    out = tmp_path / "bc"
    code = main([
        "bc", "--encoder", "random:vit_tiny_patch16:32", "--demos", str(root), "--suite", "dmcontrol", "--out", str(out),
        "--set", "bc_epochs=1", "--set", "bc_eval_every=1", "--set", "episodes=1", "--set", "horizon=20", "--set", "image_size=32",
        "--task", "reacher-hard", "--seed", "100", "--workers", "0", f"cache_dir={tmp_path / 'cache'}", "--no-progress",
    ])
    assert code == 0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    record = records[-1]
    assert record["task"] == "reacher-hard" and 0.0 <= record["return"] <= 20.0  # 20 steps: return <= 20
    assert record["score_kind"] == "expert" and record["score"] == pytest.approx(100 * record["return"] / record["expert_return"])
    # Short episodes never reach the demo return threshold: without keep_failed they are dropped.
    with pytest.raises(DataError, match="kept no episode"):
        collect_demos("dmcontrol", ["reacher-hard"], tmp_path / "dropped", num_episodes=1, base_seed=3, image_size=32,
                      horizon=10, max_attempts=1, workers=1, progress=False)


def test_render_flags_applied():
    images = {}
    for shadows in (False, True):
        with DMControlEnv("walker-stand", cameras=("0",), image_size=48, render=RenderConfig(shadows=shadows)) as env:
            assert env._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] == shadows
            assert not env._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION]
            images[shadows] = env.reset(0).images["0"]
    assert not np.array_equal(images[False], images[True])


def test_reacher_state_is_its_observation_with_angles_as_cos_sin():
    from eval.suites.dmcontrol import flat_observation

    env = load_env("reacher-hard", seed=5)
    observation = env.reset().observation
    for _ in range(30):  # spin the unlimited shoulder past a turn
        observation = env.step(np.array([1.0, 0.0])).observation
    state = state_vector("reacher-hard", observation)
    angles = observation["position"]
    np.testing.assert_allclose(state[:4], [np.cos(angles[0]), np.sin(angles[0]), np.cos(angles[1]), np.sin(angles[1])], atol=1e-6)
    np.testing.assert_allclose(state[4:], np.concatenate([observation["to_target"], observation["velocity"]]), atol=1e-6)
    assert np.abs(state).max() <= max(1.0, np.abs(observation["velocity"]).max()) + 1e-6
    walker = load_env("walker-stand", seed=5).reset().observation
    np.testing.assert_array_equal(state_vector("walker-stand", walker), flat_observation(walker))


@pytest.mark.parametrize("task", ["reacher-hard", "point_mass-easy", "cartpole-balance_sparse"])
def test_scripted_expert_reaches_the_target_deterministically(task):
    """The closed-form experts: the same actions from the same state, and the target held at the end."""
    suite = get_suite("dmcontrol")
    with suite.make_env(task, cameras=(), image_size=0) as env:
        expert = suite.make_expert(env, expert="scripted")
        runs = []
        for _ in range(2):
            observation = env.reset(7)
            expert.reset(7)
            actions, rewards = [], []
            for _ in range(150):
                actions.append(expert.act(observation))
                observation, reward, _, _ = env.step(actions[-1])
                rewards.append(reward)
            runs.append((np.array(actions), np.array(rewards)))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert np.abs(runs[0][0]).max() <= 1.0
    assert runs[0][1][-10:].min() > 0.95  # at the target for the last 10 steps
    with pytest.raises(ValueError, match="no scripted dmcontrol expert"):
        with suite.make_env("walker-stand", cameras=(), image_size=0) as env:
            suite.make_expert(env, expert="scripted")
