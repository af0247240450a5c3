"""Vectorised DMControl rewards for planning: each task's dm_control reward on batches of states.

`TaskReward(task, model)(qpos, qvel, sensordata)` returns the reward dm_control's `get_reward`
would give at each of the (..., nq) / (..., nv) / (..., nsensordata) states, computed with numpy
over the whole batch at once (no per-sample Python calls). The quantities the rewards read from
MuJoCo's derived data (walker torso height and uprightness, the reacher finger position) are
computed from qpos with the models' planar kinematics; the rest come from qvel and the models'
own sensors. `dm_control.utils.rewards.tolerance` is already vectorised and is used as is, so the
shaping of each reward is the library's own. `planning_bonus` adds the small dense terms a planner
needs where the reward is sparse (finger spin, reacher); it is never part of the reported return.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control.utils import rewards

# Task name -> (dm_control domain, task).
DOMAIN_TASKS: dict[str, tuple[str, str]] = {
    "finger-spin": ("finger", "spin"),
    "reacher-easy": ("reacher", "easy"),
    "reacher-hard": ("reacher", "hard"),
    "cheetah-run": ("cheetah", "run"),
    "walker-stand": ("walker", "stand"),
    "walker-walk": ("walker", "walk"),
}

# Constants of dm_control.suite 1.0.28 (walker.py, cheetah.py, finger.py).
_WALKER_STAND_HEIGHT = 1.2
_WALKER_WALK_SPEED = 1.0
_CHEETAH_RUN_SPEED = 10.0
_FINGER_SPIN_VELOCITY = 15.0


def _joint(model: mujoco.MjModel, name: str) -> tuple[int, int]:
    """(qpos address, dof address) of a named joint."""
    joint = model.joint(name)
    return int(joint.qposadr[0]), int(joint.dofadr[0])


def _sensor(model: mujoco.MjModel, name: str) -> int:
    return int(model.sensor(name).adr[0])


def _rotz(angle: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Rotate fixed 2-vectors `xy` (2,) by angles (...) about z -> (..., 2)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]], axis=-1)


class TaskReward:
    """The dm_control reward of one task, vectorised over states (see the module docstring).

    Bound to a model because per-episode model changes (reacher's target position and size)
    are read from it at construction: build one per episode from the episode's model.
    """

    def __init__(self, task: str, model: mujoco.MjModel):
        if task not in DOMAIN_TASKS:
            raise KeyError(f"no vectorised reward for task {task!r}; expected one of {sorted(DOMAIN_TASKS)}")
        self.task = task
        self.domain = DOMAIN_TASKS[task][0]
        if self.domain == "walker":
            self.rootz, _ = _joint(model, "rootz")
            self.rooty, _ = _joint(model, "rooty")
            self.torso_z0 = float(model.body("torso").pos[2])
            self.speed_adr = _sensor(model, "torso_subtreelinvel")
            self.move_speed = _WALKER_WALK_SPEED if task == "walker-walk" else 0.0
        elif self.domain == "cheetah":
            self.speed_adr = _sensor(model, "torso_subtreelinvel")
        elif self.domain == "finger":
            _, self.hinge_dof = _joint(model, "hinge")
        elif self.domain == "reacher":
            self.shoulder, _ = _joint(model, "shoulder")
            self.wrist, _ = _joint(model, "wrist")
            # Planar chain: arm body (shoulder hinge about z) -> hand (wrist hinge) -> finger body.
            self.arm_xy = model.body("arm").pos[:2].copy()
            self.hand_xy = model.body("hand").pos[:2].copy()
            self.finger_xy = model.body("finger").pos[:2].copy() + model.geom("finger").pos[:2]
            self.target_xy = model.geom("target").pos[:2].copy()  # a worldbody geom: its world position
            self.radii = float(model.geom("target").size[0] + model.geom("finger").size[0])

    def finger_position(self, qpos: np.ndarray) -> np.ndarray:
        """Reacher fingertip xy (..., 2) by forward kinematics of the two hinges."""
        q1, q2 = qpos[..., self.shoulder], qpos[..., self.wrist]
        return self.arm_xy + _rotz(q1, self.hand_xy) + _rotz(q1 + q2, self.finger_xy)

    def __call__(self, qpos: np.ndarray, qvel: np.ndarray, sensordata: np.ndarray) -> np.ndarray:
        if self.domain == "walker":
            height = self.torso_z0 + qpos[..., self.rootz]
            upright = (1.0 + np.cos(qpos[..., self.rooty])) / 2.0  # torso xmat zz of a y-hinge
            standing = rewards.tolerance(height, bounds=(_WALKER_STAND_HEIGHT, float("inf")), margin=_WALKER_STAND_HEIGHT / 2)
            stand_reward = (3.0 * standing + upright) / 4.0
            if self.move_speed == 0:
                return stand_reward
            move_reward = rewards.tolerance(
                sensordata[..., self.speed_adr],
                bounds=(self.move_speed, float("inf")),
                margin=self.move_speed / 2,
                value_at_margin=0.5,
                sigmoid="linear",
            )
            return stand_reward * (5.0 * move_reward + 1.0) / 6.0
        if self.domain == "cheetah":
            return rewards.tolerance(
                sensordata[..., self.speed_adr],
                bounds=(_CHEETAH_RUN_SPEED, float("inf")),
                margin=_CHEETAH_RUN_SPEED,
                value_at_margin=0,
                sigmoid="linear",
            )
        if self.domain == "finger":
            return (qvel[..., self.hinge_dof] <= -_FINGER_SPIN_VELOCITY).astype(np.float64)
        distance = np.linalg.norm(self.target_xy - self.finger_position(qpos), axis=-1)
        return rewards.tolerance(distance, bounds=(0.0, self.radii))

    def planning_bonus(self, qpos: np.ndarray, qvel: np.ndarray, sensordata: np.ndarray) -> np.ndarray:
        """Dense terms added to a sparse reward for planning only (zero for the dense tasks)."""
        if self.domain == "finger":
            # Spin the hinge the rewarded way even below the 15 rad/s threshold.
            return 0.3 * np.clip(-qvel[..., self.hinge_dof], -30.0, 30.0) / 15.0
        if self.domain == "reacher":
            distance = np.linalg.norm(self.target_xy - self.finger_position(qpos), axis=-1)
            return -distance / 0.3  # the arena is 0.6 m across
        return np.zeros(qpos.shape[:-1])
