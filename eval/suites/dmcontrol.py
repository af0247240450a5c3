"""DeepMind Control suite (dm_control 1.0.28) behind the Suite interface.

Tasks: finger-spin, reacher-hard, cheetah-run, walker-stand, walker-walk (the STP paper's five),
reacher-easy (what the CortexBench code actually runs), point_mass-easy and cartpole-balance_sparse (tasks with
scripted experts, for the CPU profile's calibrated protocol). Protocol (configs/suites/dmcontrol/):
camera 0, no proprio, history 3, metric = episode return / 10 (max 100).

- Time: one env step is one dm_control control step, no extra action repeat (walker 25 ms = 10
  physics steps, finger 20 ms = 2, cheetah 10 ms = 1, reacher 20 ms = 1); episodes are
  1000 steps, so returns lie in [0, 1000].
- Seeding: `reset(seed)` gives the initial state of `suite.load(..., task_kwargs={"random": seed})`.
  The env is built once and its task's RandomState is replaced by `RandomState(seed)` before each
  reset; a dm_control reset depends on nothing but that RandomState (physics.reset() first), and
  tests/test_dmcontrol.py checks against a fresh env per seed on every task.
- Observation: `state` is the flat dm_control observation (its OrderedDict concatenated in order; the
  reacher's joint angles as cos/sin, `state_vector`);
  `proprio` is empty. DMControl has no success signal and its metric is the return; `success` is
  "the return so far has reached DEMO_MIN_RETURN[task]" (90% of the return of the state-based
  experts the reference demos came from), so success at the last step, which the generic demo
  collection keeps, drops expert episodes below that return (and counts them).
- Replay: `replay_episode` re-simulates an episode from its seed and actions;
  `stp demos --replay-from DATASET --root NEW --image-size 224` (eval/demos.py: rerender_dataset) re-renders a
  whole demo dataset through eval/collect.py (same episodes, no re-planning).
- Rendering: `mujoco.Renderer` on the physics' own model/data, camera 0 (or a named camera) at the
  requested square size, with RenderConfig's shadow/reflection flags applied; closed explicitly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from eval.suites.base import Expert, Observation, RenderConfig, Suite, TaskEnv, make_renderer, register_suite
from stp.errors import ConfigError

TASKS: tuple[str, ...] = ("finger-spin", "reacher-easy", "reacher-hard", "cheetah-run", "walker-stand", "walker-walk",
                          "point_mass-easy", "cartpole-balance_sparse")
# Returns of the state-based RL experts behind the reference demos (shared/reference/bc-protocols.md).
REFERENCE_EXPERT_RETURN = {
    "finger-spin": 743.0, "reacher-easy": 963.0, "reacher-hard": 963.0,
    "cheetah-run": 759.0, "walker-stand": 971.0, "walker-walk": 918.0,
}
# A demo episode counts as a success once its return reaches 90% of the reference expert's.
DEMO_MIN_RETURN = {task: 0.9 * value for task, value in REFERENCE_EXPERT_RETURN.items()}


def _domain_task(task: str) -> tuple[str, str]:
    """The suite's tasks, or any other dm_control `domain-task` (e.g. `ball_in_cup-catch`, the corpus' domains)."""
    from dm_control import suite

    from eval.suites.experts.dmcontrol_costs import DOMAIN_TASKS

    if task in DOMAIN_TASKS:
        return DOMAIN_TASKS[task]
    domain, _, name = task.rpartition("-")
    if (domain, name) not in suite.ALL_TASKS:
        raise KeyError(f"unknown dmcontrol task {task!r}; expected one of {list(TASKS)} or a dm_control domain-task")
    return domain, name


def flat_observation(observation: dict[str, Any]) -> np.ndarray:
    """dm_control's observation dict, concatenated in its order, as float32."""
    return np.concatenate([np.asarray(value, dtype=np.float32).ravel() for value in observation.values()])


def state_vector(task: str, observation: dict[str, Any]) -> np.ndarray:
    """The task's state (`Observation.state`): its observation, flat, with the reacher's joint angles as (cos, sin).

    dm_control's reacher reports raw qpos: the shoulder is unlimited, so its angle grows past any range a demo
    covered and a state policy would have to learn trigonometry from a few demos (docs/evaluation.md
    "Calibration"). Every other task's observation is bounded already (finger and cartpole give cos/sin, walker
    orientations)."""
    if task.startswith("reacher"):
        angles = np.asarray(observation["position"], dtype=np.float64)
        trig = np.stack([np.cos(angles), np.sin(angles)], axis=1).ravel()  # [cos s, sin s, cos w, sin w]
        observation = {"position": trig, **{k: v for k, v in observation.items() if k != "position"}}
    return flat_observation(observation)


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
                raise ConfigError(f"{task}: camera {camera!r} not found; expected an index < {model.ncam} or one of {names}")
            self._camera_ids[camera] = camera_id
        self.image_size = int(image_size)
        self.render_config = render
        self.horizon = int(round(self.env._step_limit)) if np.isfinite(self.env._step_limit) else 1000
        self.n_sub_steps = int(self.env._n_sub_steps)  # physics steps per env step
        self.fps = int(round(1.0 / self.env.control_timestep()))  # walker 40, cheetah 100, finger / reacher 50
        self.success_return = DEMO_MIN_RETURN.get(task, float("inf"))  # no expert return: never a success
        self.episode_return = 0.0
        spec = self.env.action_spec()
        self.action_low = np.asarray(spec.minimum, dtype=np.float32)
        self.action_high = np.asarray(spec.maximum, dtype=np.float32)
        self._renderer = None
        if self.cameras and self.image_size > 0:
            self._renderer = make_renderer(model, self.image_size, render, "dmcontrol")

    def render(self) -> dict[str, np.ndarray]:
        """camera -> (H, W, 3) uint8 of the current physics state."""
        images = {}
        if self._renderer is None:
            return images
        for camera, camera_id in self._camera_ids.items():
            self._renderer.update_scene(self.physics.data.ptr, camera=camera_id)  # keeps make_renderer's scene.flags
            images[camera] = self._renderer.render().copy()
        return images

    def _observation(self, time_step) -> Observation:
        return Observation(
            images=self.render(),
            proprio=np.zeros(0, dtype=np.float32),
            state=state_vector(self.task, time_step.observation),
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

    Returns arrays in the demo layout of eval/collect.py (frame t is the observation before action t):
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


@register_suite("dmcontrol")
class DMControlSuite(Suite):
    name = "dmcontrol"
    evaluation_tasks = ("finger-spin", "reacher-hard", "cheetah-run", "walker-stand", "walker-walk")

    def available_tasks(self) -> tuple[str, ...]:
        return TASKS

    def held_out_tasks(self) -> set[str]:
        """Every dm_control task of a domain that an evaluation task or a profile's protocol task uses (reacher-easy
        shares reacher-hard's arm and target): what a pre-training corpus leaves out."""
        from dm_control import suite

        tasks = set(self.evaluation_tasks).union(*(self.protocol(profile).tasks for profile in ("cpu", "gpu")))
        domains = {_domain_task(task)[0] for task in tasks}
        return tasks | {f"{domain}-{name}" for domain, name in suite.ALL_TASKS if domain in domains}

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

    def make_expert(self, env: TaskEnv, action_noise: float = 0.0, replay_from: str | None = None,
                    expert: str = "planner") -> Expert:
        """The sampling-based MPC expert with the task's settings from configs/experts/dmcontrol.yaml
        (`expert="planner"`), the planner distilled into a deterministic state MLP (`expert="mlp"`,
        eval/experts/distill.py, weights in eval/suites/experts/distilled/{task}), or a closed-form controller
        (`expert="scripted"`, eval/suites/experts/dmcontrol_scripted.py: reacher, point_mass, cartpole); with `replay_from`
        (a demo dataset, `rerender_dataset`), one that plays that dataset's actions."""
        from eval.suites.experts.planner import PlanningExpert

        if not isinstance(env, DMControlEnv):
            raise TypeError(f"the dmcontrol expert needs a DMControlEnv, got {type(env).__name__}")
        if expert not in ("planner", "mlp", "scripted"):
            raise ValueError(f"dmcontrol expert must be 'planner', 'mlp' or 'scripted', got {expert!r}")
        if expert == "scripted" and not replay_from:
            from eval.suites.experts.dmcontrol_scripted import ScriptedDMControlExpert

            return ScriptedDMControlExpert(env, action_noise=action_noise)
        if expert == "mlp" and not replay_from:
            from eval.suites.experts.mlp import MLPExpert, distilled_folder, load_mlp

            return MLPExpert(load_mlp(distilled_folder(env.task)), action_noise=action_noise)
        planner = PlanningExpert(env, action_noise=action_noise)
        if replay_from:  # rerender_dataset: play the source dataset's actions
            return ReplayExpert(env, recorded_actions(replay_from), planner)
        return planner


# --------------------------------------------------------------------------------------------
# Re-rendering a demo dataset by replay (another image size or camera, no re-planning)
# --------------------------------------------------------------------------------------------


def recorded_actions(root: str | Path) -> dict[tuple[str, int], np.ndarray]:
    """(task, episode_seed) -> (T, A) actions of every episode of a demo dataset at `root`."""
    from stp.data.lerobot import open_dataset

    dataset = open_dataset(root)
    columns = dataset.hf_dataset.select_columns(["action", "episode_seed", "episode_index", "task_index"]).with_format("numpy")
    tasks = {int(index): str(name) for name, index in zip(dataset.meta.tasks.index, dataset.meta.tasks["task_index"])}
    actions = np.stack(columns["action"]).astype(np.float32)
    seeds = np.asarray(columns["episode_seed"]).reshape(-1)
    episodes = np.asarray(columns["episode_index"]).reshape(-1)
    task_index = np.asarray(columns["task_index"]).reshape(-1)
    out = {}
    for episode in np.unique(episodes):
        rows = np.flatnonzero(episodes == episode)
        out[(tasks[int(task_index[rows[0]])], int(seeds[rows[0]]))] = actions[rows]
    return out


class ReplayExpert(Expert):
    """Plays an episode's recorded actions; seeds the dataset lacks (dropped episodes) are re-planned.

    The planner is seeded by the episode seed, so a re-planned dropped episode fails again and is
    dropped again: the re-rendered dataset keeps the same episodes as its source.
    """

    def __init__(self, env: TaskEnv, episodes: dict[tuple[str, int], np.ndarray], fallback: Expert):
        self.env, self.episodes, self.fallback = env, episodes, fallback
        self.actions: np.ndarray | None = None
        self.t = 0

    def reset(self, seed: int) -> None:
        self.actions = self.episodes.get((self.env.task, int(seed)))
        self.t = 0
        if self.actions is None:
            self.fallback.reset(seed)

    def act(self, observation: Observation) -> np.ndarray:
        if self.actions is None:
            return self.fallback.act(observation)
        if self.t >= len(self.actions):
            raise IndexError(f"{self.env.task}: the recorded episode has {len(self.actions)} actions; the replay asked for more")
        self.t += 1
        return self.actions[self.t - 1]
