"""MetaWorld (metaworld 3.1.1, mujoco 3.3.0) behind the Suite interface.

What this adds to the raw v3 environments, and why:
- Seeding. `SawyerXYZEnv.reset(seed=...)` ignores its seed, and with the goal-observable
  classes' default `_freeze_rand_vec=True` every reset gives the same scene. We unfreeze
  the task vector, draw it from the env's own generator (`seeded_rand_vec=True`, seeded by
  `env.seed(seed)` at every reset) and clear the whole MuJoCo state (`mj_resetData`, which
  also clears warm-starts and mocap targets left by the previous episode), so the same seed
  always gives the same initial scene whatever ran before it.
- Cameras. `top_cap2` is the reference benchmark's view (CortexBench `mujoco_vc`): a camera
  at (0, 0.9, 0.6) aimed at the table link at (0, 0.6, 0). v3 has no such camera, so it is a
  free `MjvCamera` with that eye and target (the model's default fovy, 45 degrees). The
  built-in cameras (topview, corner, corner2-4, behindGripper, gripperPOV) are available by
  name. The corner cameras' up axes point down in the XML (written for mujoco-py, which
  flipped frames), so images of any camera whose up axis points below the horizon are
  rotated 180 degrees: every image is the right way up.
- Rendering. One `mujoco.Renderer` per env renders all its cameras; shadows and
  reflections come from `RenderConfig` (off by default: on a CPU they cost ~3-4x per frame).
  `close()` frees the GL context explicitly.
- Proprio = the first 4 observation dims (hand xyz + gripper opening), as the reference.
- Episodes never end early: success is read at the last step (the reference metric);
  `done` is only the env's own 500-step truncation.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from eval.suites.base import Expert, Observation, RenderConfig, Suite, TaskEnv, make_renderer, register_suite
from stp.errors import ConfigError

# The STP paper's (and CortexBench's) five MetaWorld evaluation tasks.
EVALUATION_TASKS: tuple[str, ...] = ("assembly", "bin-picking", "button-press-topdown", "drawer-open", "hammer")

# The reference's top_cap2 camera: eye and look-at point in world coordinates.
TOP_CAP2_EYE = np.array([0.0, 0.9, 0.6])
TOP_CAP2_TARGET = np.array([0.0, 0.6, 0.0])
DEFAULT_CAMERAS: tuple[str, ...] = ("top_cap2",)


def _env_classes() -> dict[str, type]:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    return {key.removesuffix("-v3-goal-observable"): cls for key, cls in ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE.items()}


def all_tasks() -> tuple[str, ...]:
    """Every v3 task name without the version suffix (e.g. 'drawer-open')."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return tuple(name.removesuffix("-v3") for name in ALL_V3_ENVIRONMENTS)


def _free_camera(eye: np.ndarray, target: np.ndarray):
    """A free MjvCamera at `eye` looking at `target` (MuJoCo: eye = lookat - distance * forward)."""
    import mujoco

    offset = eye - target
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = target
    camera.distance = float(np.linalg.norm(offset))
    forward = -offset / camera.distance
    camera.elevation = math.degrees(math.asin(forward[2]))
    camera.azimuth = math.degrees(math.atan2(forward[1], forward[0]))
    return camera


class MetaWorldEnv(TaskEnv):
    """One goal-observable v3 task; seeded at `reset(seed)`; renders its cameras every step."""

    def __init__(self, task: str, cameras: tuple[str, ...], image_size: int, render: RenderConfig):
        import mujoco

        classes = _env_classes()
        name = task.removesuffix("-v3")
        if name not in classes:
            raise KeyError(f"unknown MetaWorld task {task!r}; expected one of {sorted(classes)}")
        self.task = name
        self.cameras = tuple(cameras)
        self.image_size = int(image_size)
        self.render_config = render
        self.env = classes[name]()
        self.env._freeze_rand_vec = False
        self.env.seeded_rand_vec = True
        self.horizon = int(self.env.max_path_length)
        self.action_low = self.env.action_space.low.astype(np.float32)
        self.action_high = self.env.action_space.high.astype(np.float32)
        self.fps = int(round(1.0 / self.env.dt))  # control rate: 80 Hz (frame_skip 5 x 2.5 ms)
        self._obs: np.ndarray | None = None
        self._success = False

        self._renderer = None
        self._views: dict[str, Any] = {}
        self._rotate: dict[str, bool] = {}
        if self.cameras:
            model = self.env.model
            mujoco.mj_forward(model, self.env.data)
            names = [model.camera(i).name for i in range(model.ncam)]
            for camera in self.cameras:
                if camera == "top_cap2":
                    self._views[camera] = _free_camera(TOP_CAP2_EYE, TOP_CAP2_TARGET)
                    self._rotate[camera] = False
                elif camera in names:
                    cam_id = names.index(camera)
                    self._views[camera] = cam_id
                    up = self.env.data.cam_xmat[cam_id].reshape(3, 3)[:, 1]
                    self._rotate[camera] = bool(up[2] < 0)
                else:
                    raise ConfigError(f"unknown MetaWorld camera {camera!r}; expected one of {['top_cap2', *names]}")
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.image_size)
            model.vis.global_.offheight = max(model.vis.global_.offheight, self.image_size)
            self._renderer = make_renderer(model, self.image_size, render, "metaworld")

    def render(self) -> dict[str, np.ndarray]:
        """Every camera's (H, W, 3) uint8 image of the current state, the right way up."""
        images = {}
        for camera, view in self._views.items():
            self._renderer.update_scene(self.env.data, camera=view)
            image = self._renderer.render()
            images[camera] = np.ascontiguousarray(image[::-1, ::-1]) if self._rotate[camera] else image.copy()
        return images

    def _observation(self, obs: np.ndarray, success: bool) -> Observation:
        self._obs, self._success = obs, success
        state = obs.astype(np.float32)
        return Observation(images=self.render(), proprio=state[:4].copy(), state=state, success=success)

    def reset(self, seed: int) -> Observation:
        import mujoco

        mujoco.mj_resetData(self.env.model, self.env.data)
        self.env.seed(int(seed))
        obs, _ = self.env.reset()
        return self._observation(obs, success=False)

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, dict[str, Any]]:
        action = np.clip(np.asarray(action, dtype=np.float32), self.action_low, self.action_high)
        obs, reward, terminated, truncated, info = self.env.step(action)
        success = bool(info.get("success", 0.0))
        return self._observation(obs, success), float(reward), bool(terminated or truncated), dict(info)

    def snapshot(self) -> dict[str, Any]:
        """Physics (qpos, qvel, mocap, warm start), the env's step counter and its previous-frame observation."""
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(self.env.model, spec))
        mujoco.mj_getState(self.env.model, self.env.data, physics, spec)
        return {"physics": physics, "path_length": self.env.curr_path_length, "prev_obs": self.env._prev_obs.copy(),
                "last_stable_obs": None if self.env._last_stable_obs is None else self.env._last_stable_obs.copy(),
                "obs": self._obs.copy(), "success": self._success}

    def restore(self, snapshot: dict[str, Any]) -> Observation:
        import mujoco

        mujoco.mj_setState(self.env.model, self.env.data, snapshot["physics"], mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.env.model, self.env.data)
        self.env.curr_path_length = snapshot["path_length"]
        self.env._prev_obs = snapshot["prev_obs"].copy()
        self.env._last_stable_obs = None if snapshot["last_stable_obs"] is None else snapshot["last_stable_obs"].copy()
        return self._observation(snapshot["obs"].copy(), snapshot["success"])

    @property
    def raw_observation(self) -> np.ndarray:
        """The last full 39-D observation (float64), what the scripted policies read."""
        if self._obs is None:
            raise RuntimeError("call reset(seed) before reading the observation")
        return self._obs

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if getattr(self.env, "mujoco_renderer", None) is not None:
            self.env.close()


class MetaWorldExpert(Expert):
    """The task's `metaworld.policies` scripted policy plus optional seeded Gaussian action noise."""

    def __init__(self, env: MetaWorldEnv, action_noise: float = 0.0):
        from metaworld.policies import ENV_POLICY_MAP

        key = f"{env.task}-v3"
        if key not in ENV_POLICY_MAP:
            raise NotImplementedError(f"no scripted MetaWorld policy for task {env.task!r}")
        if action_noise < 0:
            raise ValueError(f"action_noise must be >= 0, got {action_noise}")
        self.env = env
        self.policy = ENV_POLICY_MAP[key]()
        self.action_noise = float(action_noise)
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(int(seed))

    def act(self, observation: Observation) -> np.ndarray:
        with warnings.catch_warnings():  # the policies warn when their gains exceed the [-1, 1] clip
            warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
            action = np.asarray(self.policy.get_action(self.env.raw_observation), dtype=np.float32)
        self.label = np.clip(action, self.env.action_low, self.env.action_high)
        if self.action_noise > 0:
            action = action + self.rng.normal(0.0, self.action_noise, size=action.shape).astype(np.float32)
        return np.clip(action, self.env.action_low, self.env.action_high)


@register_suite("metaworld")
class MetaWorldSuite(Suite):
    name = "metaworld"
    evaluation_tasks = EVALUATION_TASKS

    def available_tasks(self) -> tuple[str, ...]:
        return all_tasks()

    def held_out_tasks(self) -> set[str]:
        """The evaluation tasks, their variants (`button-press-topdown-wall`) and the tasks on their objects."""
        related = {"assembly": ["disassemble"], "drawer-open": ["drawer-close"]}
        held = set(self.evaluation_tasks)
        for task in self.evaluation_tasks:
            held.update(t for t in all_tasks() if t.startswith(task))
            held.update(related.get(task, []))
        return held

    def make_env(
        self,
        task: str,
        cameras: tuple[str, ...] | None = None,
        image_size: int = 112,
        render: RenderConfig = RenderConfig(),
    ) -> MetaWorldEnv:
        return MetaWorldEnv(task, DEFAULT_CAMERAS if cameras is None else tuple(cameras), image_size, render)

    def make_expert(self, env: TaskEnv, action_noise: float = 0.0) -> MetaWorldExpert:
        if not isinstance(env, MetaWorldEnv):
            raise TypeError(f"expected a MetaWorldEnv, got {type(env).__name__}")
        return MetaWorldExpert(env, action_noise)
