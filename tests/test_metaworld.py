"""The MetaWorld suite on the real simulator: seeding, cameras, rendering, experts, protocols."""

import numpy as np
import pytest

from eval.suites import RenderConfig, get_suite
from eval.suites.metaworld import EVALUATION_TASKS, MetaWorldEnv
from stp.config import load_config
from stp.errors import UserError
from stp.train import TrainConfig

SIZE = 48


@pytest.fixture(scope="module")
def suite():
    return get_suite("metaworld")


def test_tasks(suite):
    tasks = suite.available_tasks()
    assert len(tasks) == 50
    assert set(EVALUATION_TASKS) <= set(tasks)
    assert suite.evaluation_tasks == ("assembly", "bin-picking", "button-press-topdown", "drawer-open", "hammer")


def test_unknown_task_and_camera_name_the_bad_value(suite):
    with pytest.raises(KeyError, match="drawer-opn"):
        suite.make_env("drawer-opn", cameras=())
    with pytest.raises(UserError, match="top_cap3"):
        suite.make_env("drawer-open", cameras=("top_cap3",), image_size=SIZE)


@pytest.mark.parametrize("task", ["drawer-open", "button-press-topdown", "hammer"])
def test_expert_solves_evaluation_task_from_several_seeds(suite, task):
    horizon = suite.protocol("cpu").horizon
    with suite.make_env(task, cameras=()) as env:
        expert = suite.make_expert(env)
        for seed in (100, 101, 102):
            obs = env.reset(seed)
            expert.reset(seed)
            for _ in range(horizon):
                obs, _, done, info = env.step(expert.act(obs))
                if done:
                    break
            assert obs.success and info["success"], f"{task} seed {seed}: expert failed within {horizon} steps"


def test_same_seed_same_scene_different_seed_different_scene(suite):
    with suite.make_env("bin-picking", cameras=("top_cap2", "corner"), image_size=SIZE) as env:
        first = env.reset(7)
        expert = suite.make_expert(env)
        expert.reset(7)
        obs = first
        for _ in range(40):  # move things around before resetting again
            obs, *_ = env.step(expert.act(obs))
        again = env.reset(7)
        other = env.reset(8)
    with suite.make_env("bin-picking", cameras=("top_cap2", "corner"), image_size=SIZE) as fresh_env:
        fresh = fresh_env.reset(7)
    for obs in (again, fresh):
        np.testing.assert_array_equal(first.state, obs.state)
        for camera in ("top_cap2", "corner"):
            np.testing.assert_array_equal(first.images[camera], obs.images[camera])
    assert np.abs(first.state - other.state).max() > 1e-3  # the object / goal positions move
    assert not np.array_equal(first.images["top_cap2"], other.images["top_cap2"])


def test_observation_layout(suite):
    with suite.make_env("hammer", cameras=("top_cap2", "gripperPOV"), image_size=SIZE) as env:
        obs = env.reset(0)
        assert set(obs.images) == {"top_cap2", "gripperPOV"}
        for image in obs.images.values():
            assert image.shape == (SIZE, SIZE, 3) and image.dtype == np.uint8 and image.std() > 5
        assert obs.state.shape == (39,) and obs.state.dtype == np.float32
        np.testing.assert_array_equal(obs.proprio, obs.state[:4])  # hand xyz + gripper
        np.testing.assert_allclose(obs.proprio[:3], env.env.tcp_center, atol=0.05)
        assert env.action_dim == 4 and env.horizon == 500 and env.fps == 80


def test_snapshot_restore_replays_exactly(suite):
    env = suite.make_env("reach", cameras=("corner",), image_size=32)
    try:
        env.reset(3)
        rng = np.random.default_rng(0)
        for _ in range(5):
            env.step(rng.uniform(-1, 1, 4))
        snapshot = env.snapshot()
        actions = rng.uniform(-1, 1, (10, 4))
        first = [env.step(a) for a in actions]
        restored = env.restore(snapshot)
        assert np.array_equal(restored.state, env.restore(snapshot).state)
        second = [env.step(a) for a in actions]
        for (o1, r1, _, _), (o2, r2, _, _) in zip(first, second):
            assert np.array_equal(o1.state, o2.state) and r1 == r2
            assert np.array_equal(o1.images["corner"], o2.images["corner"])
    finally:
        env.close()


def test_no_cameras_no_renderer(suite):
    with suite.make_env("drawer-open", cameras=()) as env:
        obs = env.reset(0)
        assert obs.images == {} and env._renderer is None


@pytest.mark.parametrize("camera", ["corner", "corner2", "corner3", "corner4", "behindGripper"])
def test_images_are_the_right_way_up(suite, camera):
    """Over the pixels of small geoms, world height must decrease down the image (tilted cameras)."""
    with suite.make_env("assembly", cameras=(camera,), image_size=64) as env:
        env.reset(0)
        env._renderer.enable_segmentation_rendering()
        segmentation = env.render()[camera][..., 0]  # geom id per pixel (-1: background)
        env._renderer.disable_segmentation_rendering()
        model, data = env.env.model, env.env.data
        rows, cols = np.nonzero(segmentation >= 0)
        ids = segmentation[rows, cols]
        small = np.linalg.norm(model.geom_size[ids], axis=1) < 0.2  # big geoms' centres say little
        assert small.sum() > 100
        assert np.corrcoef(rows[small], data.geom_xpos[ids[small], 2])[0, 1] < -0.5


def test_top_cap2_has_no_roll(suite):
    """The steep top_cap2 view: its GL camera's up vector points up, so no rotation is applied."""
    with suite.make_env("assembly", cameras=("top_cap2",), image_size=SIZE) as env:
        env.reset(0)
        env.render()
        assert env._renderer.scene.camera[0].up[2] > 0 and not env._rotate["top_cap2"]


def test_top_cap2_pose():
    """The free camera sits at (0, 0.9, 0.6) and looks at (0, 0.6, 0), like the reference's top_cap2."""
    from eval.suites.metaworld import TOP_CAP2_EYE, TOP_CAP2_TARGET, _free_camera

    camera = _free_camera(TOP_CAP2_EYE, TOP_CAP2_TARGET)
    az, el = np.radians(camera.azimuth), np.radians(camera.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    np.testing.assert_allclose(camera.lookat - camera.distance * forward, TOP_CAP2_EYE, atol=1e-9)
    np.testing.assert_allclose(camera.lookat, TOP_CAP2_TARGET)


def test_shadows_are_configurable(suite):
    images = {}
    for shadows in (False, True):
        with suite.make_env("drawer-open", cameras=("top_cap2",), image_size=SIZE, render=RenderConfig(shadows=shadows)) as env:
            images[shadows] = env.reset(3).images["top_cap2"].astype(int)
    assert np.abs(images[True] - images[False]).mean() > 0.5


def test_expert_noise_is_seeded(suite):
    def actions(seed, noise):
        with suite.make_env("drawer-open", cameras=()) as env:
            expert = suite.make_expert(env, action_noise=noise)
            obs = env.reset(5)
            expert.reset(seed)
            out = []
            for _ in range(10):
                out.append(expert.act(obs))
                obs, *_ = env.step(out[-1])
            return np.stack(out)

    np.testing.assert_array_equal(actions(1, 0.3), actions(1, 0.3))
    assert not np.allclose(actions(1, 0.3), actions(2, 0.3))
    np.testing.assert_array_equal(actions(1, 0.0), actions(2, 0.0))
    assert np.all(np.abs(actions(1, 5.0)) <= 1.0)  # clipped to the action space


def test_protocols(suite):
    gpu = suite.protocol("gpu")
    assert gpu.tasks == EVALUATION_TASKS and gpu.cameras == ("top_cap2",)
    assert (gpu.num_demos, gpu.history_window, gpu.use_proprio, gpu.seeds, gpu.episodes, gpu.horizon) == (
        25, 3, True, (100, 200, 300), 25, 500)
    assert (gpu.bc_epochs, gpu.bc_batch_size, gpu.bc_lr, gpu.bc_eval_every) == (100, 256, 1e-3, 5)
    post = load_config(TrainConfig, "post_pretrain/metaworld_gpu")  # STP paper Table 5
    assert (post.epochs, post.effective_batch_size, post.data.frame_interval) == (50, 1024, 4)
    assert gpu.metric == "success" and gpu.render == RenderConfig()
    cpu = suite.protocol("cpu")
    # the calibrated cpu profile: the paper's tasks that pass the gate (docs/calibration/gate.md), not bin-picking
    assert set(cpu.tasks) == set(EVALUATION_TASKS) - {"bin-picking"} and cpu.image_size <= 128 and cpu.horizon < gpu.horizon
    assert cpu.render == gpu.render  # identical rendering for demos and evaluation
    # Every encoder of a comparison at one input size: 224 px (the paper's ViT input), 112 px on the CPU.
    assert (gpu.encoder_image_size, cpu.encoder_image_size) == (224, 112)


def test_env_is_a_task_env(suite):
    env = suite.make_env("reach", cameras=())
    assert isinstance(env, MetaWorldEnv)
    env.close()
    env.close()  # closing twice is harmless


def test_expert_measurement_command(tmp_path, capsys):
    import json

    from stp.cli import main

    out = tmp_path / "experts.json"
    assert main(["experts", "--task", "button-press-topdown", "--episodes", "2", "--base-seed", "100",
                 "--json", str(out)]) == 0
    (record,) = json.loads(out.read_text())
    assert record["task"] == "button-press-topdown" and record["episodes"] == 2 and record["horizon"] == 200
    assert record["success_rate"] == 1.0 and record["seconds_per_episode"] > 0
    assert "| button-press-topdown | 1.00 |" in capsys.readouterr().out


def test_no_egl_errors_at_exit():
    import subprocess
    import sys
    from pathlib import Path

    code = ("from eval.suites import get_suite\n"
            "env = get_suite('metaworld').make_env('reach', cameras=('top_cap2', 'corner'), image_size=32)\n"
            "env.reset(0); env.close()\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr and "EGLError" not in result.stderr
