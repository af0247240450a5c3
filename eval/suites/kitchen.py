"""Franka Kitchen on gymnasium-robotics 1.4.2 `FrankaKitchen-v1`, one task per env, seeded scenes.

The STP paper evaluates on R3M's RoboHive v0.0.5 kitchen (mujoco-py, MuJoCo 2.1), which does
not run here; `FrankaKitchen-v1` ships the same kitchen model. Differences that matter:

* `FrankaKitchen-v1.reset` restores one fixed state whatever the seed, so this suite adds its
  own seeded initial-state randomisation in the spirit of the R3M kitchen (which shifts the
  desk by U(+-0.1) m at reset): at `reset(seed)`, with `rng = np.random.default_rng(seed)`,
    - the 7 arm joints are jittered by U(+-JOINT_JITTER) x their joint range (3 %, i.e.
      0.08-0.17 rad), clipped to the range; the fingers start open as in the env;
    - the whole desk (counters, oven, knobs, light, cabinets, microwave) is shifted by
      U(+-DESK_SHIFT) m in x and y (the kettle moves with it, staying on its burner).
  The same seed gives the same scene for demos and evaluation; the cameras stay fixed in the
  world, so the kitchen moves in the images as in R3M.
* Success: a task is complete when its goal error is under 0.3 (the env's own rule,
  `BONUS_THRESH`, on the env's goal joints). R3M counts an episode as solved when the goal is
  met for more than 5 steps; here `Observation.success` is the per-step completion and the
  episode ends (`done`) once it has held for `HOLD_STEPS` = 6 consecutive steps, so
  "success at the last step" (the suite-wide metric) equals R3M's rule whenever the episode
  ends early, and is the plain last-step success at the horizon.
* Horizon: the modern env moves joints at most 0.16 rad per 80 ms step (actions are joint
  velocities clipped to [-1, 1] and scaled by 2), so the reference's 50 steps do not open the
  hinge door; `HORIZON` = 150 steps (12 s) covers the scripted experts (latest first success
  over 50 seeds: step 122, or 139 with action noise 0.1; docs/kitchen.md).
* Cameras: the env's `left_cap` / `right_cap` sit at counter height and miss the arm and the
  objects; they are re-posed (`CAMERA_POSES`) to view the workspace from the front left and
  front right, like R3M's `left_cap2` / `right_cap2`.

Observations: images of `left_cap` / `right_cap` rendered by one `mujoco.Renderer` per env
(shadows and reflections off unless `RenderConfig` turns them on); proprio = the 9 robot joint
positions as the env observes them (with its small observation noise); state = the env's 59-D
observation, the 3-D desk offset and the world positions of the end effector and of the handle, switch and
knob sites (`STATE_SITES`, 30-D): 92-D. The env's observation is joint space only, so a policy fed it alone
has to learn the arm's forward kinematics to find a handle; with 50 demos it stopped centimetres short
(docs/evaluation.md, "Calibration measured").
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from eval.suites.base import Expert, Observation, RenderConfig, Suite, TaskEnv, make_renderer, register_suite
from stp.errors import ConfigError

# Suite task name -> FrankaKitchen-v1 task name.
TASKS: dict[str, str] = {
    "slide-cabinet": "slide cabinet",
    "light-switch": "light switch",
    "hinge-cabinet": "hinge cabinet",
    "bottom-burner": "bottom burner",
    "top-burner": "top burner",
    "microwave": "microwave",
}
# The STP paper's five (R3M: sliding door, light on, door open, knob turn, microwave).
EVALUATION_TASKS = ("slide-cabinet", "light-switch", "hinge-cabinet", "bottom-burner", "microwave")
CAMERAS = ("left_cap", "right_cap")

# The env's own left_cap / right_cap sit at counter height (z 1.8) and see counter tops and
# cabinet fronts, not the arm or the objects; like R3M's left_cap2 / right_cap2 views, the suite
# re-poses them to look at the workspace from the front left and front right (world frame,
# fixed: the desk moves in the images). Camera position -> point it looks at; vertical fov.
CAMERA_POSES = {
    "left_cap": ((-1.1, -0.5, 2.75), (-0.3, 0.55, 2.15)),
    "right_cap": ((0.8, -0.5, 2.75), (-0.3, 0.55, 2.15)),
}
CAMERA_FOVY = 60.0
JOINT_JITTER = 0.03  # fraction of each arm joint's range
DESK_SHIFT = 0.1  # metres, x and y
HOLD_STEPS = 6  # success held for more than 5 steps ends the episode
# Sites whose world positions close the state vector: the end effector, then every task's handle or knob.
STATE_SITES = ("end_effector", "slide_site", "light_site", "hinge_site1", "hinge_site2", "microhandle_site",
               "knob1_site", "knob2_site", "knob3_site", "knob4_site")
HORIZON = 150


def look_at_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera orientation (it looks along its -z, image up is its +y) facing `target`."""
    z = (pos - target) / np.linalg.norm(pos - target)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([x, y, z], axis=1).reshape(-1))
    return quat


def canonical_task(task: str) -> str:
    """Accept 'bottom-burner', 'bottom burner' or 'bottom_burner'."""
    name = task.strip().lower().replace(" ", "-").replace("_", "-")
    if name not in TASKS:
        raise ValueError(f"unknown kitchen task {task!r}; expected one of {sorted(TASKS)}")
    return name


class KitchenTaskEnv(TaskEnv):
    """One FrankaKitchen-v1 task with seeded initial-state randomisation and camera rendering."""

    def __init__(
        self,
        task: str,
        cameras: tuple[str, ...] = CAMERAS,
        image_size: int = 112,
        render: RenderConfig = RenderConfig(),
        horizon: int = HORIZON,
    ) -> None:
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import (
            BONUS_THRESH,
            OBS_ELEMENT_GOALS,
            OBS_ELEMENT_INDICES,
            KitchenEnv,
        )

        self.task = canonical_task(task)
        self.env_task = TASKS[self.task]
        for camera in cameras:
            if camera not in CAMERAS:
                raise ConfigError(f"unknown kitchen camera {camera!r}; expected some of {CAMERAS}")
        self.cameras = tuple(cameras)
        self.image_size = int(image_size)
        self.horizon = int(horizon)
        self.render_config = render
        self.env = KitchenEnv(
            tasks_to_complete=[self.env_task], terminate_on_tasks_completed=False, remove_task_when_completed=False
        )
        self.model, self.data = self.env.model, self.env.data
        self.goal_indices = OBS_ELEMENT_INDICES[self.env_task]
        self.goal = OBS_ELEMENT_GOALS[self.env_task]
        self.threshold = BONUS_THRESH
        self.action_low = self.env.action_space.low.astype(np.float32)
        self.action_high = self.env.action_space.high.astype(np.float32)
        self.dt = float(self.env.robot_env.dt)
        self.fps = int(self.env.metadata["render_fps"])  # 12 (the control rate is 1 / 0.08 s = 12.5 Hz)
        # Position-actuator targets are ctrl = q_obs + action * ACTION_SCALE (velocity x dt).
        self.action_scale = float(self.env.robot_env.act_rng[0] * self.dt)
        self.desk_id = self.model.body("desk").id
        self.desk_pos0 = self.model.body_pos[self.desk_id].copy()
        self.init_qpos = self.env.robot_env.init_qpos.copy()
        self.arm_range = self.model.jnt_range[:7].copy()
        self.desk_offset = np.zeros(3)
        self.state_site_ids = [self.model.site(name).id for name in STATE_SITES]
        for camera, (pos, target) in CAMERA_POSES.items():
            cam = self.model.cam(camera)
            cam.pos[:], cam.quat[:] = pos, look_at_quat(np.array(pos), np.array(target))
            self.model.cam_fovy[cam.id] = CAMERA_FOVY
        self.renderer: mujoco.Renderer | None = None
        if self.cameras:
            self.renderer = make_renderer(self.model, self.image_size, render, "kitchen")
        self._env_obs: np.ndarray | None = None
        self._success_run = 0
        self._steps = 0

    # --- scene -----------------------------------------------------------------------------
    def sample_scene(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(arm joint positions, desk offset) of the scene fixed by `seed`."""
        rng = np.random.default_rng(seed)
        low, high = self.arm_range[:, 0], self.arm_range[:, 1]
        arm = self.init_qpos[:7] + rng.uniform(-1.0, 1.0, 7) * JOINT_JITTER * (high - low)
        arm = np.clip(arm, low + 1e-3, high - 1e-3)
        desk = np.array([*rng.uniform(-DESK_SHIFT, DESK_SHIFT, 2), 0.0])
        return arm, desk

    def reset(self, seed: int) -> Observation:
        seed = int(seed)
        self.env.reset(seed=seed)  # seeds the env's observation noise
        arm, desk = self.sample_scene(seed)
        self.desk_offset = desk
        self.model.body_pos[self.desk_id] = self.desk_pos0 + desk
        qpos = self.init_qpos.copy()
        qpos[:7] = arm
        qpos[23:26] += desk  # the kettle's free joint: keep it on its burner
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        self.data.ctrl[:9] = qpos[:9]
        mujoco.mj_forward(self.model, self.data)
        robot_obs = self.env.robot_env._get_obs()  # refreshes the env's last observed joints
        self._env_obs = self.env._get_obs(robot_obs)["observation"]
        self._success_run = 0
        self._steps = 0
        return self._observation()

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, dict[str, Any]]:
        if self._env_obs is None:
            raise RuntimeError("call reset(seed) before step()")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (9,):
            raise ValueError(f"kitchen actions are 9-D, got shape {action.shape}")
        obs, _, _, _, _ = self.env.step(action)
        self._env_obs = obs["observation"]
        self._steps += 1
        observation = self._observation()
        self._success_run = self._success_run + 1 if observation.success else 0
        done = self._success_run >= HOLD_STEPS
        info = {"goal_error": self.goal_error(), "success_steps": self._success_run, "steps": self._steps}
        return observation, float(observation.success), done, info

    def goal_error(self) -> float:
        return float(np.linalg.norm(self.data.qpos[self.goal_indices] - self.goal))

    def _observation(self) -> Observation:
        sites = self.data.site_xpos[self.state_site_ids].ravel()
        state = np.concatenate([self._env_obs, self.desk_offset, sites]).astype(np.float32)
        return Observation(
            images=self.render(),
            proprio=self._env_obs[:9].astype(np.float32),
            state=state,
            success=self.goal_error() < self.threshold,
        )

    def render(self) -> dict[str, np.ndarray]:
        if self.renderer is None:
            return {}
        images = {}
        for camera in self.cameras:
            self.renderer.update_scene(self.data, camera=camera)
            images[camera] = self.renderer.render().copy()  # mujoco.Renderer returns it upright
        return images

    # --- helpers for experts ---------------------------------------------------------------
    @property
    def observed_qpos(self) -> np.ndarray:
        """The joint positions the env adds the action to (its last noisy observation)."""
        return self.env.robot_env._last_robot_qpos

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        self.env.close()


@register_suite("kitchen")
class KitchenSuite(Suite):
    name = "kitchen"
    evaluation_tasks = EVALUATION_TASKS

    def available_tasks(self) -> tuple[str, ...]:
        return tuple(TASKS)

    def make_env(
        self,
        task: str,
        cameras: tuple[str, ...] | None = None,
        image_size: int = 112,
        render: RenderConfig = RenderConfig(),
    ) -> KitchenTaskEnv:
        return KitchenTaskEnv(task, CAMERAS if cameras is None else tuple(cameras), image_size, render)

    def make_expert(self, env: TaskEnv, action_noise: float = 0.0) -> Expert:
        from eval.suites.experts.kitchen import KitchenExpert

        if not isinstance(env, KitchenTaskEnv):
            raise TypeError(f"the kitchen expert needs a KitchenTaskEnv, got {type(env).__name__}")
        return KitchenExpert(env, action_noise=action_noise)
