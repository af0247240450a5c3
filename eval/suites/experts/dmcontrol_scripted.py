"""Scripted DMControl experts: closed-form controllers of the observation, for the tasks that have one.

Why: the sampling planner's action depends on its random samples and its warm-started plan, so its labels
are noise a cloned policy cannot fit (docs/evaluation.md "Calibration"). These experts are deterministic
functions of dm_control's observation vector (the `state` BC's state row sees), near the planner's return,
and cost well under a millisecond per step (`seconds_per_episode` in docs/calibration/experts_dmcontrol_scripted_*.json).

- reacher-easy / reacher-hard: closed-form inverse kinematics of the two-link arm (links 0.12 m, dm_control
  reacher.xml) to the target, always the same elbow (wrist angle >= 0), then a joint-space PD law. One elbow
  keeps the law continuous in the state (choosing the nearer elbow jumps between solutions, which a cloned
  policy averages into a stall).
- point_mass-easy: a PD law to the target at the origin.
- cartpole-balance_sparse: LQR on the model linearised at the upright pole (finite differences of one
  control step, scipy's discrete Riccati solution); the task's sparse reward pays only an upright, centred pole,
  where the dense balance reward pays a falling one too, so a blind policy keeps little of it.

`DMControlSuite.make_expert(expert="scripted")`; `SCRIPTED_TASKS` names the tasks.
"""

from __future__ import annotations

import numpy as np

from eval.suites.base import StateFeedbackExpert

_ARM, _HAND = 0.12, 0.12  # reacher.xml: hand body at 0.12 m along the arm, finger at 0.12 m along the hand


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def reacher_action(state: np.ndarray, kp: float = 10.0, kd: float = 0.5) -> np.ndarray:
    """Torques in [-1, 1] from the reacher state [cos s, sin s, cos w, sin w, to_target x, y, velocities x 2]
    (eval.suites.dmcontrol.state_vector)."""
    shoulder, wrist = np.arctan2(state[1], state[0]), np.arctan2(state[3], state[2])
    to_target, velocity = state[4:6], state[6:8]
    finger = np.array([_ARM * np.cos(shoulder) + _HAND * np.cos(shoulder + wrist),
                       _ARM * np.sin(shoulder) + _HAND * np.sin(shoulder + wrist)])
    target = finger + to_target
    cos_goal = np.clip((target @ target - _ARM**2 - _HAND**2) / (2 * _ARM * _HAND), -1.0, 1.0)
    wrist_goal = float(np.arccos(cos_goal))
    shoulder_goal = np.arctan2(target[1], target[0]) - np.arctan2(_HAND * np.sin(wrist_goal), _ARM + _HAND * np.cos(wrist_goal))
    error = np.array([_wrap(shoulder_goal - shoulder), wrist_goal - wrist])  # the wrist is limited (+-2.79 rad): no wrap
    return np.clip(kp * error - kd * velocity, -1.0, 1.0)


def point_mass_action(state: np.ndarray, kp: float = 30.0, kd: float = 5.0) -> np.ndarray:
    """Forces in [-1, 1] from the point_mass observation [x, y, vx, vy]: PD to the target at the origin."""
    return np.clip(-kp * state[0:2] - kd * state[2:4], -1.0, 1.0)


def cartpole_lqr_gain(model, state_cost=(1.0, 10.0, 0.1, 0.1), action_cost: float = 0.1) -> np.ndarray:
    """(1, 4) LQR gain on [cart x, pole angle, their velocities] of the cartpole linearised at rest upright."""
    import mujoco
    import scipy.linalg

    data = mujoco.MjData(model)  # its own data: the env's is untouched
    size = model.nq + model.nv

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.qvel[:], data.ctrl[:] = x[:model.nq], x[model.nq:], u
        mujoco.mj_step(model, data)  # one control step (cartpole: one physics step of 10 ms)
        return np.concatenate([data.qpos, data.qvel])

    x0, u0, eps = np.zeros(size), np.zeros(model.nu), 1e-5
    a = np.stack([(step(x0 + eps * e, u0) - step(x0 - eps * e, u0)) / (2 * eps) for e in np.eye(size)], axis=1)
    b = np.stack([(step(x0, u0 + eps * e) - step(x0, u0 - eps * e)) / (2 * eps) for e in np.eye(model.nu)], axis=1)
    q, r = np.diag(state_cost), action_cost * np.eye(model.nu)
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)


def cartpole_controller(env):
    """Forces in [-1, 1] from the cartpole state [x, cos, sin, x velocity, angular velocity]."""
    gain = cartpole_lqr_gain(env.physics.model.ptr)

    def action(state: np.ndarray) -> np.ndarray:
        angle = np.arctan2(state[2], state[1])
        return np.clip(-gain @ np.array([state[0], angle, state[3], state[4]]), -1.0, 1.0)

    return action


# task -> controller factory (env -> state -> action)
SCRIPTED_TASKS = {"reacher-easy": lambda env: reacher_action, "reacher-hard": lambda env: reacher_action,
                  "point_mass-easy": lambda env: point_mass_action, "cartpole-balance_sparse": cartpole_controller}


class ScriptedDMControlExpert(StateFeedbackExpert):
    """A scripted controller of the task's observation; `action_noise` adds seeded Gaussian noise."""

    def __init__(self, env, action_noise: float = 0.0):
        if env.task not in SCRIPTED_TASKS:
            raise ValueError(f"no scripted dmcontrol expert for {env.task!r}; expected one of {sorted(SCRIPTED_TASKS)}")
        controller = SCRIPTED_TASKS[env.task](env)
        super().__init__(lambda state: controller(np.asarray(state, dtype=np.float64)), action_noise)
