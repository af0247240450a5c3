"""DeepMind Control suite (dm_control 1.0.28) behind the Suite interface.

Tasks: finger-spin, reacher-hard, cheetah-run, walker-stand, walker-walk (the STP paper's five) and
reacher-easy (what the CortexBench code actually runs). Protocol (configs/suites/dmcontrol/):
camera 0, no proprio, history 3, metric = episode return / 10 (max 100).

- Time: one env step is one dm_control control step, no extra action repeat (walker 25 ms = 10
  physics steps, finger 20 ms = 2, cheetah 10 ms = 1, reacher 20 ms = 1); episodes are
  1000 steps, so returns lie in [0, 1000].
- Seeding: `reset(seed)` gives the initial state of `suite.load(..., task_kwargs={"random": seed})`.
  The env is built once and its task's RandomState is replaced by `RandomState(seed)` before each
  reset; a dm_control reset depends on nothing but that RandomState (physics.reset() first), and
  tests/test_dmcontrol.py checks against a fresh env per seed on every task.
- Observation: `state` is the flat dm_control observation (its OrderedDict concatenated in order);
  `proprio` is empty. DMControl has no success signal and its metric is the return; `success` is
  "the return so far has reached DEMO_MIN_RETURN[task]" (90% of the return of the state-based
  experts the reference demos came from), so success at the last step, which the generic demo
  collection keeps, drops expert episodes below that return (and counts them).
- Rendering: `mujoco.Renderer` on the physics' own model/data, camera 0 (or a named camera) at the
  requested square size, with RenderConfig's shadow/reflection flags applied; closed explicitly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from eval.suites.base import Expert, Observation, RenderConfig, Suite, TaskEnv

TASKS: tuple[str, ...] = ("finger-spin", "reacher-easy", "reacher-hard", "cheetah-run", "walker-stand", "walker-walk")
# Returns of the state-based RL experts behind the reference demos (shared/reference/bc-protocols.md).
REFERENCE_EXPERT_RETURN = {
    "finger-spin": 743.0, "reacher-easy": 963.0, "reacher-hard": 963.0,
    "cheetah-run": 759.0, "walker-stand": 971.0, "walker-walk": 918.0,
}
# A demo episode counts as a success once its return reaches 90% of the reference expert's.
DEMO_MIN_RETURN = {task: 0.9 * value for task, value in REFERENCE_EXPERT_RETURN.items()}


def _domain_task(task: str) -> tuple[str, str]:
    from eval.experts.dmcontrol_costs import DOMAIN_TASKS

    if task not in DOMAIN_TASKS:
        raise KeyError(f"unknown dmcontrol task {task!r}; expected one of {list(TASKS)}")
    return DOMAIN_TASKS[task]


def flat_observation(observation: dict[str, Any]) -> np.ndarray:
    """dm_control's observation dict, concatenated in its order, as float32."""
    return np.concatenate([np.asarray(value, dtype=np.float32).ravel() for value in observation.values()])


def load_env(task: str, seed: int = 0):
    """The dm_control environment of `task`, its task RandomState seeded with `seed`."""
    from dm_control import suite

    domain, name = _domain_task(task)
    return suite.load(domain, name, task_kwargs={"random": seed})


class DMControlEnv(TaskEnv):
    """One dm_control task, rendered from its cameras after every reset and step."""

    def __init__(
        self,
        task: str,
        cameras: tuple[str, ...] = ("0",),
        image_size: int = 112,
        render: RenderConfig = RenderConfig(),
    ):
        import mujoco

        self.task = task
        self.env = load_env(task)
        self.physics = self.env.physics
        model = self.physics.model.ptr
        self.cameras = tuple(cameras)
        self._camera_ids = {}
        for camera in self.cameras:
            camera_id = int(camera) if str(camera).isdigit() else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if not 0 <= camera_id < model.ncam:
                names = [model.camera(i).name for i in range(model.ncam)]
                raise ValueError(f"{task}: camera {camera!r} not found; expected an index < {model.ncam} or one of {names}")
            self._camera_ids[camera] = camera_id
        self.image_size = int(image_size)
        self.render_config = render
        self.horizon = int(round(self.env._step_limit)) if np.isfinite(self.env._step_limit) else 1000
        self.fps = int(round(1.0 / self.env.control_timestep()))  # walker 40, cheetah 100, finger / reacher 50
        self.success_return = DEMO_MIN_RETURN[task]
        self.episode_return = 0.0
        spec = self.env.action_spec()
        self.action_low = np.asarray(spec.minimum, dtype=np.float32)
        self.action_high = np.asarray(spec.maximum, dtype=np.float32)
        self._renderer = None
        if self.cameras and self.image_size > 0:
            self._renderer = mujoco.Renderer(model, self.image_size, self.image_size)
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = render.shadows
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = render.reflections

    def render(self) -> dict[str, np.ndarray]:
        """camera -> (H, W, 3) uint8 of the current physics state."""
        import mujoco

        images = {}
        if self._renderer is None:
            return images
        for camera, camera_id in self._camera_ids.items():
            self._renderer.update_scene(self.physics.data.ptr, camera=camera_id)
            # update_scene keeps scene.flags, but set them again in case another user changed them.
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.render_config.shadows
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.render_config.reflections
            images[camera] = self._renderer.render().copy()
        return images

    def _observation(self, time_step) -> Observation:
        return Observation(
            images=self.render(),
            proprio=np.zeros(0, dtype=np.float32),
            state=flat_observation(time_step.observation),
            success=self.episode_return >= self.success_return,
        )

    def reset(self, seed: int) -> Observation:
        self.env.task._random = np.random.RandomState(seed)
        self.seed = int(seed)
        self.episode_return = 0.0
        return self._observation(self.env.reset())

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, dict[str, Any]]:
        action = np.clip(np.asarray(action, dtype=np.float64), self.action_low, self.action_high)
        time_step = self.env.step(action)
        reward = float(time_step.reward or 0.0)
        self.episode_return += reward
        return self._observation(time_step), reward, bool(time_step.last()), {"discount": float(time_step.discount or 0.0)}

    def physics_state(self) -> np.ndarray:
        """The full MuJoCo physics state (mjSTATE_FULLPHYSICS: time, qpos, qvel, act)."""
        import mujoco

        model, data = self.physics.model.ptr, self.physics.data.ptr
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, state, spec)
        return state

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def replay_episode(
    task: str,
    seed: int,
    actions: np.ndarray,
    cameras: tuple[str, ...] = ("0",),
    image_size: int = 112,
    render: RenderConfig = RenderConfig(),
) -> dict[str, np.ndarray]:
    """Re-simulate an episode from its reset seed and recorded actions (the simulator is deterministic).

    Returns arrays in the demo layout of eval/demos.py (frame t is the observation before action t):
    `image.{camera}` (T, H, W, 3) uint8, `state` (T, D) flat observations, `action` (T, A), and the
    results of action t, `reward` (T,) and `success` (T,). So a dataset is re-rendered at another
    image size or camera without re-planning.
    """
    actions = np.asarray(actions, dtype=np.float32)
    frames: dict[str, list[np.ndarray]] = {camera: [] for camera in cameras}
    states, step_rewards, successes = [], [], []
    with DMControlEnv(task, cameras=cameras, image_size=image_size, render=render) as env:
        observation = env.reset(seed)
        for action in actions:
            for camera in cameras:
                frames[camera].append(observation.images[camera])
            states.append(observation.state)
            observation, reward, done, _ = env.step(action)
            step_rewards.append(reward)
            successes.append(observation.success)
            if done:
                break
    out = {f"image.{camera}": np.stack(images) for camera, images in frames.items()}
    out.update(state=np.stack(states), action=actions[: len(states)], reward=np.asarray(step_rewards, dtype=np.float32))
    out["success"] = np.asarray(successes, dtype=bool)
    return out


class DMControlSuite(Suite):
    name = "dmcontrol"
    evaluation_tasks = ("finger-spin", "reacher-hard", "cheetah-run", "walker-stand", "walker-walk")

    def available_tasks(self) -> tuple[str, ...]:
        return TASKS

    def make_env(
        self,
        task: str,
        cameras: tuple[str, ...] | None = None,
        image_size: int = 112,
        render: RenderConfig = RenderConfig(),
    ) -> TaskEnv:
        if task not in TASKS:
            raise KeyError(f"unknown dmcontrol task {task!r}; expected one of {list(TASKS)}")
        return DMControlEnv(task, cameras=("0",) if cameras is None else tuple(cameras), image_size=image_size, render=render)

    def make_expert(self, env: TaskEnv, action_noise: float = 0.0) -> Expert:
        """The sampling-based MPC expert with the task's settings from configs/experts/dmcontrol.yaml."""
        from eval.experts.planner import PlanningExpert

        if not isinstance(env, DMControlEnv):
            raise TypeError(f"the dmcontrol expert needs a DMControlEnv, got {type(env).__name__}")
        return PlanningExpert(env, action_noise=action_noise)
