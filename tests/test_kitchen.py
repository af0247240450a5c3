"""Franka-Kitchen suite on the real FrankaKitchen-v1 simulator: seeded scenes, rendering, experts, demos."""

import mujoco
import numpy as np
import pytest

from eval.collect import collect_demos
from eval.episode import rollout_expert
from stp.data.lerobot import open_dataset
from eval.suites import RenderConfig, get_suite
from eval.suites.kitchen import CAMERAS, DESK_SHIFT, EVALUATION_TASKS, HOLD_STEPS, JOINT_JITTER, STATE_SITES, TASKS, KitchenTaskEnv
from stp.config import load_config
from stp.train import TrainConfig


@pytest.fixture(scope="module")
def suite():
    return get_suite("kitchen")


def test_suite_interface(suite):
    assert set(EVALUATION_TASKS) <= set(suite.available_tasks()) == set(TASKS)
    protocol = suite.protocol("gpu")
    assert protocol.cameras == CAMERAS and protocol.history_window == 1 and protocol.use_proprio
    assert protocol.seeds == (123, 124, 125) and protocol.episodes == 50 and protocol.num_demos == 25
    assert (protocol.bc_epochs, protocol.bc_batch_size, protocol.bc_policy) == (480, 32, "mlp2_tanh")
    # R3M: one policy per camera view, the views' results averaged (the paper profile); the cpu profile concatenates.
    assert protocol.views == "per_view" and suite.protocol("cpu").views == "concat"
    post = load_config(TrainConfig, "post_pretrain/kitchen_gpu")  # STP paper Table 5
    assert (post.epochs, post.effective_batch_size, post.data.frame_interval) == (100, 128, 4)
    suite.protocol("cpu").validate()
    # The calibrated cpu profile records DART demos by default (arm noise 0.1, labels before the noise).
    from eval.collect import DemoOptions, plan_collection

    spec = plan_collection("kitchen", "microwave", DemoOptions()).spec
    assert spec.action_noise == suite.protocol("cpu").demo_action_noise > 0 and spec.noise_free_labels
    corpus = plan_collection("kitchen-corpus", "top-burner:expert", DemoOptions()).spec  # a corpus records what ran
    assert (corpus.action_noise, corpus.noise_free_labels) == (0.0, False)
    with pytest.raises(ValueError, match="unknown kitchen task 'kettle-boil'"):
        suite.make_env("kettle-boil", cameras=())
    with pytest.raises(ValueError, match="unknown kitchen camera 'top'"):
        suite.make_env("microwave", cameras=("top",))


def test_same_seed_same_scene_different_seeds_differ(suite):
    with suite.make_env("microwave", cameras=()) as env:
        first = env.reset(5)
        qpos, desk = env.data.qpos.copy(), env.model.body_pos[env.desk_id].copy()
        env.step(np.ones(9, dtype=np.float32))  # disturb, then reset to the same seed
        again = env.reset(5)
        np.testing.assert_array_equal(env.data.qpos, qpos)
        np.testing.assert_array_equal(env.model.body_pos[env.desk_id], desk)
        np.testing.assert_array_equal(again.state, first.state)
        np.testing.assert_array_equal(again.proprio, first.proprio)
        other = env.reset(6)
        assert np.abs(env.data.qpos[:7] - qpos[:7]).max() > 1e-3
        assert np.abs(env.model.body_pos[env.desk_id] - desk).max() > 1e-3
        assert np.abs(other.state - first.state).max() > 1e-3
    # The randomisation stays in its documented ranges, over many seeds.
    with KitchenTaskEnv("slide-cabinet", cameras=()) as env:
        width = env.arm_range[:, 1] - env.arm_range[:, 0]
        for seed in range(50):
            arm, offset = env.sample_scene(seed)
            assert np.all(np.abs(arm - env.init_qpos[:7]) <= JOINT_JITTER * width + 1e-9)
            assert np.all(np.abs(offset[:2]) <= DESK_SHIFT) and offset[2] == 0.0


def test_observation_layout_and_success_rule(suite):
    with suite.make_env("slide-cabinet", cameras=()) as env:
        obs = env.reset(0)
        assert obs.images == {} and obs.proprio.shape == (9,) and obs.state.shape == (92,)
        assert obs.proprio.dtype == np.float32 and not obs.success
        # The desk offset follows the env's 59-D observation; the kettle moved with the desk.
        np.testing.assert_allclose(obs.state[59:62], env.desk_offset, atol=1e-6)
        # Then the world positions of the end effector and the handle / knob sites, which move with the desk.
        sites = obs.state[62:].reshape(len(STATE_SITES), 3)
        np.testing.assert_allclose(sites[0], env.data.site("end_effector").xpos, atol=1e-6)
        np.testing.assert_allclose(sites[STATE_SITES.index("slide_site")], env.data.site("slide_site").xpos, atol=1e-6)
        assert env.desk_offset[0] != 0.0
        moved = env.reset(1).state[62:].reshape(len(STATE_SITES), 3) - sites
        np.testing.assert_allclose(moved[1:], np.broadcast_to(env.desk_offset - obs.state[59:62], moved[1:].shape), atol=1e-6)
        np.testing.assert_allclose(env.data.qpos[23:26], env.init_qpos[23:26] + env.desk_offset)
        # Open the slide door by hand: success per step, `done` once it has held HOLD_STEPS steps.
        env.data.qpos[env.goal_indices] = 0.3
        dones = []
        for _ in range(HOLD_STEPS):
            obs, reward, done, info = env.step(np.zeros(9, dtype=np.float32))
            dones.append(done)
            assert obs.success and reward == 1.0 and info["goal_error"] < 0.3
        assert dones == [False] * (HOLD_STEPS - 1) + [True]


def test_renders_both_cameras_upright():
    """Both views, uint8, upright: the range hood (painted red) appears above the kettle (painted blue)."""
    with KitchenTaskEnv("microwave", cameras=CAMERAS, image_size=64, render=RenderConfig()) as env:
        model = env.model
        for body, rgba in (("hoodroot", (1, 0, 0, 1)), ("kettleroot", (0, 0, 1, 1))):
            geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(body).id]
            model.geom_matid[geoms] = -1
            model.geom_rgba[geoms] = rgba
        obs = env.reset(0)
        assert env.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] == 0
        for camera in CAMERAS:
            image = obs.images[camera]
            assert image.shape == (64, 64, 3) and image.dtype == np.uint8
            red = (image[..., 0] > 150) & (image[..., 1] < 60) & (image[..., 2] < 60)
            blue = (image[..., 2] > 150) & (image[..., 0] < 60) & (image[..., 1] < 60)
            assert red.sum() > 5 and blue.sum() > 5, camera
            assert np.nonzero(red)[0].mean() < np.nonzero(blue)[0].mean(), camera
        assert not np.array_equal(obs.images["left_cap"], obs.images["right_cap"])
    assert env.renderer is None  # closed explicitly


@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_succeeds_on_randomised_scenes(suite, task):
    with suite.make_env(task, cameras=()) as env:
        expert = suite.make_expert(env)
        for seed in (123, 124, 125):
            _, info = rollout_expert(env, expert, seed, env.horizon, record=False)
            assert info["success"], (task, seed, info)
            assert info["length"] < env.horizon  # ended by the held-success rule


def test_expert_with_action_noise_is_seeded_and_still_succeeds(suite):
    with suite.make_env("light-switch", cameras=()) as env:
        expert = suite.make_expert(env, action_noise=0.1)
        runs = []
        for _ in range(2):
            obs, actions = env.reset(7), []
            expert.reset(7)
            for _ in range(10):
                actions.append(expert.act(obs))
                obs, *_ = env.step(actions[-1])
            runs.append(np.stack(actions))
        np.testing.assert_array_equal(runs[0], runs[1])
        _, info = rollout_expert(env, expert, 8, env.horizon, record=False)
        assert info["success"]
        # DART's label: the action before the noise, which touches the 7 arm joints only (the fingers keep theirs)
        obs = env.reset(9)
        expert.reset(9)
        rng = np.random.default_rng(9 + 7919)  # KitchenExpert.reset's noise stream
        for _ in range(10):
            action = expert.act(obs)
            noise = rng.normal(0.0, 0.1, 7)
            np.testing.assert_array_equal(action[7:], expert.label[7:])
            inside = np.abs(expert.label[:7] + noise) < 1.0
            np.testing.assert_allclose(action[:7][inside], (expert.label[:7] + noise)[inside], atol=1e-6)
            obs, *_ = env.step(action)


@pytest.mark.slow
def test_demo_dataset_round_trips_through_lerobot(tmp_path):
    root = tmp_path / "slide"
    summary = collect_demos("kitchen", "slide-cabinet", root, num_episodes=2, base_seed=123, image_size=32, progress=False)
    dataset = open_dataset(root)
    table = dataset.hf_dataset.with_format("numpy")[:]
    assert dataset.num_episodes == 2 == summary["episodes"] and dataset.fps == 12
    features = dataset.meta.features
    for camera in CAMERAS:
        assert features[f"observation.images.{camera}"]["dtype"] == "image"
        assert tuple(features[f"observation.images.{camera}"]["shape"]) == (32, 32, 3)
    assert tuple(features["observation.state"]["shape"]) == (9,)
    assert tuple(features["observation.environment_state"]["shape"]) == (92,)
    assert tuple(features["action"]["shape"]) == (9,)
    assert sorted(set(table["episode_seed"].ravel().tolist())) == [123, 124]
    episodes = table["episode_index"].ravel()
    for episode in (0, 1):
        rows = np.flatnonzero(episodes == episode)
        assert table["next.success"].ravel()[rows[-1]]  # successful episodes only
        seed = int(table["episode_seed"].ravel()[rows[0]])
        with KitchenTaskEnv("slide-cabinet", cameras=()) as env:
            first = env.reset(seed)
        np.testing.assert_allclose(table["observation.environment_state"][rows[0]], first.state, atol=1e-6)
        np.testing.assert_allclose(table["observation.state"][rows[0]], first.proprio, atol=1e-6)
    frame = dataset[0]
    assert tuple(frame["observation.images.left_cap"].shape) == (3, 32, 32)
