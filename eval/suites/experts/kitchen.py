"""Scripted Franka-Kitchen experts: end-effector waypoint controllers, closed-loop on the simulator.

Each step the expert reads the simulator state (site, joint-anchor and joint positions), picks an
end-effector target (position, orientation, gripper) from a small per-task phase machine, and
turns it into the env's action:

* at reset, a kinematic IK solve (a scratch `MjData`, a few start postures, joints kept inside
  their ranges, either roll of the symmetric hand) gives the pre-grasp posture; the arm goes
  there in joint space first (the env's folded start posture cannot reach the left of the
  kitchen within its joint limits), and it is the nullspace posture of the episode;
* then a reference point moves in a straight line to each target and damped least-squares IK
  on `mj_jacSite` of the `end_effector` site (position + orientation, nullspace pull, joints
  projected into their ranges) gives the joint targets; the motion part of the action is
  scaled as a whole into [-1, 1], so the hand keeps its direction;
* gravity feed-forward: the env's position actuators (`ctrl = q_obs + 0.16 a`) sag under
  gravity, so the target is offset by `qfrc_bias / kp`;
* doors and knobs are moved along their joint arc: the next handle target is the current handle
  position rotated about the joint axis by a small step, so the fingers push the handle where it
  can actually go; when the handle slips out of the fingers (a stalled door), the expert lets go,
  backs off and grasps again.

Optional Gaussian action noise (seeded in `reset(seed)`) varies the demonstrations; the
controller is closed-loop, so it corrects the noise on the next step.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from eval.suites.base import Expert, Observation

# End-effector orientation with the fingers pointing forward (+y, into the kitchen) and the
# finger (closing) axis along world x: columns are the site's x, y, z axes in the world.
R_FORWARD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
OPEN, CLOSE = 1.0, -1.0
# Start guesses for the pre-grasp IK solve: the env's start posture family with the shoulder
# off its limit, and an elbow-up posture with the fingers forward.
IK_GUESSES = (
    np.array([-1.0, -1.2, 1.5, -2.1, 0.0, 1.7, 1.2]),
    np.array([0.0, -0.5, 0.0, -2.2, 0.0, 1.7, 0.0]),
    np.array([-1.5, -0.9, 1.5, -1.0, 0.0, 1.0, 0.8]),
)
HINGE_DROP = 0.135  # m below the handle centre, under its lower standoff
HINGE_YAW = 0.5  # share of the reach yaw
KNOB_PITCH = -0.3  # rad about world x: fingers tilted up a little, which keeps the wrist (joint 6) off its limit
REF_LEAD = 0.06  # metres the IK reference may run ahead of the hand (bounds the push force)
READY_TOL = 0.1  # rad: the joint-space move to the pre-grasp posture is done


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.asarray(axis, dtype=np.float64), float(angle))
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def reach_yaw(pos: np.ndarray, share: float = 0.5) -> float:
    """A yaw that turns the fingers part of the way towards `pos` as seen from the robot base
    (at the world origin, facing +y): far-left targets are out of reach with the fingers
    pointing straight ahead."""
    return share * float(np.arctan2(-pos[0], pos[1]))


def orientation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector taking `current` to `target` (world frame)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (target @ current.T).reshape(-1))
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


@dataclass
class Target:
    pos: np.ndarray
    rot: np.ndarray
    grip: float  # OPEN or CLOSE
    max_step: float = 0.05  # metres of end-effector motion asked per step


class KitchenExpert(Expert):
    """Waypoint expert for every task of `eval.suites.kitchen` (one phase machine per task)."""

    damping = 0.05  # DLS lambda
    null_gain = 0.2
    rot_weight = 0.5
    gain = 1.5  # joint-target overshoot: the position servo covers part of the way per 80 ms step

    def __init__(self, env, action_noise: float = 0.0) -> None:
        self.env = env
        self.model, self.data = env.model, env.data
        self.action_noise = float(action_noise)
        self.ee_site = self.model.site("end_effector").id
        self.q_nominal = IK_GUESSES[0].copy()
        self.roll = np.eye(3)
        self.scratch = mujoco.MjData(self.model)
        self.q_low = self.model.jnt_range[:7, 0] + 0.01
        self.q_high = self.model.jnt_range[:7, 1] - 0.01
        self.kp = self.model.actuator_gainprm[:7, 0].copy()
        self.plan = {
            "slide-cabinet": self._slide_cabinet,
            "light-switch": self._light_switch,
            "hinge-cabinet": self._hinge_cabinet,
            "bottom-burner": self._knob,
            "top-burner": self._knob,
            "microwave": self._microwave,
        }[env.task]
        self.reset(0)

    # --- Expert interface -------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """Seed the noise and plan the first move: a joint-space move to an IK pre-grasp posture."""
        self.rng = np.random.default_rng(int(seed) + 7919)
        self.phase = "approach"
        self.timer = 0
        self.memory: dict[str, float] = {}
        self.ref = None
        first = self.plan()
        # The hand is symmetric under a half turn about its axis: grasp with whichever roll
        # leaves the joints further from their limits.
        solutions = [self.solve_ik(first.pos, first.rot @ rot_z(roll)) for roll in (0.0, np.pi)]
        self.roll = rot_z(np.pi) if solutions[1][1] < solutions[0][1] else np.eye(3)
        self.q_nominal = min(solutions, key=lambda sol: sol[1])[0]
        self.ready_grip = first.grip
        self.goto("ready")

    def act(self, observation: Observation) -> np.ndarray:
        if self.phase == "ready":
            action = self.track_joints(self.q_nominal, self.ready_grip)
            if np.abs(self.data.qpos[:7] - self.q_nominal).max() < READY_TOL:
                self.goto("approach")
        else:
            self.target = self.plan()
            action = self.track(self.target)
        self.timer += 1
        self.label = np.clip(action, -1.0, 1.0).astype(np.float32)
        if self.action_noise > 0:
            action[:7] = action[:7] + self.rng.normal(0.0, self.action_noise, 7)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    # --- low level --------------------------------------------------------------------------
    @property
    def ee_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.ee_site].copy()

    @property
    def ee_rot(self) -> np.ndarray:
        return self.data.site_xmat[self.ee_site].reshape(3, 3).copy()

    def site(self, name: str) -> np.ndarray:
        return self.data.site(name).xpos.copy()

    def joint(self, name: str) -> float:
        return float(self.data.qpos[self.model.joint(name).qposadr[0]])

    def joint_frame(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        jid = self.model.joint(name).id
        return self.data.xanchor[jid].copy(), self.data.xaxis[jid].copy()

    def ik(
        self, pos: np.ndarray, rot: np.ndarray, q: np.ndarray, iterations: int, null_gain: float, margin: float = 0.0
    ) -> tuple[np.ndarray, float]:
        """Kinematic damped least-squares IK on a scratch copy of the state.

        Position and (weighted) orientation of the `end_effector` site; the nullspace pulls
        towards `q_nominal`; joint limits are handled by projecting each iterate into the range.
        Returns the joints and the remaining position error.
        """
        model, scratch = self.model, self.scratch
        scratch.qpos[:] = self.data.qpos
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        low, high = self.q_low + margin, self.q_high - margin
        q = np.clip(q, low, high)
        eye6, eye7 = self.damping**2 * np.eye(6), np.eye(7)
        for _ in range(iterations):
            scratch.qpos[:7] = q
            mujoco.mj_kinematics(model, scratch)
            mujoco.mj_comPos(model, scratch)
            mujoco.mj_jacSite(model, scratch, jacp, jacr, self.ee_site)
            jac = np.vstack([jacp[:, :7], self.rot_weight * jacr[:, :7]])
            dp = pos - scratch.site_xpos[self.ee_site]
            dr = orientation_error(rot, scratch.site_xmat[self.ee_site].reshape(3, 3))
            err = np.concatenate([dp, self.rot_weight * dr])
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + eye6)
            dq = pinv @ err + (eye7 - pinv @ jac) @ (null_gain * (self.q_nominal - q))
            q = np.clip(q + dq, low, high)
        scratch.qpos[:7] = q
        mujoco.mj_kinematics(model, scratch)
        return q, float(np.linalg.norm(pos - scratch.site_xpos[self.ee_site]))

    def solve_ik(self, pos: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, float]:
        """The pre-grasp posture: the best IK solution from a few start guesses (smallest
        position error, then the largest joint-limit margin). It is the episode's ready posture
        (reached by a joint-space move) and its nullspace posture."""
        best, best_score = None, np.inf
        for guess in (*IK_GUESSES, self.data.qpos[:7].copy()):
            self.q_nominal = np.clip(guess, self.q_low, self.q_high)
            q, error = self.ik(pos, rot, guess, iterations=100, null_gain=0.02, margin=0.15)
            margin = np.min(np.minimum(q - self.q_low, self.q_high - q))
            score = error + 0.01 * max(0.0, 0.3 - margin)
            if score < best_score:
                best, best_score = q.copy(), score
        return best, best_score

    def track_joints(self, q_target: np.ndarray, grip: float = OPEN) -> np.ndarray:
        """Joint-space move (used to leave the env's folded start posture for the ready posture)."""
        return self.joint_action(self.gain * (q_target - self.data.qpos[:7]), grip)

    def track(self, target: Target) -> np.ndarray:
        """Move a reference point along the straight line to the target (at most `max_step`
        per step, at most REF_LEAD ahead of the hand), solve IK for it and command those joints
        with gravity feed-forward (`qfrc_bias / kp`: position actuators sag otherwise)."""
        ee = self.ee_pos
        if self.ref is None:
            self.ref = ee
        step = target.pos - self.ref
        norm = np.linalg.norm(step)
        if norm > target.max_step:
            step *= target.max_step / norm
        self.ref = self.ref + step
        lead = self.ref - ee
        if np.linalg.norm(lead) > REF_LEAD:
            self.ref = ee + lead * (REF_LEAD / np.linalg.norm(lead))
        q = self.data.qpos[:7].copy()
        q_sol, _ = self.ik(self.ref, target.rot @ self.roll, q, iterations=6, null_gain=self.null_gain / 6)
        return self.joint_action(self.gain * (q_sol - q), target.grip)

    def joint_action(self, dq: np.ndarray, grip: float) -> np.ndarray:
        """The env action for the joint targets q + dq, plus gravity feed-forward.

        The env clips each action to [-1, 1] (0.16 rad per step); the motion part is scaled down
        as a whole instead, so the hand keeps its Cartesian direction.
        """
        hold = self.data.qpos[:7] + self.data.qfrc_bias[:7] / self.kp - self.env.observed_qpos[:7]
        a_hold, a_move = hold / self.env.action_scale, dq / self.env.action_scale
        peak = np.abs(a_move).max()
        room = 1.0 - np.abs(a_hold).max()
        if peak > room > 0:
            a_move *= room / peak
        action = np.zeros(9)
        action[:7] = a_hold + a_move
        action[7:] = grip
        return action

    def near(self, pos: np.ndarray, tol: float) -> bool:
        return bool(np.linalg.norm(self.ee_pos - pos) < tol)

    def settled(self, speed: float = 0.1) -> bool:
        """The end effector moves slower than `speed` m/s (no overshoot into a handle)."""
        jacp = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, None, self.ee_site)
        return bool(np.linalg.norm(jacp @ self.data.qvel) < speed)

    def goto(self, phase: str) -> None:
        self.phase, self.timer = phase, 0

    def hold(self, grip: float = CLOSE) -> Target:
        if "hold" not in self.memory:  # keep the hand where the task was solved
            self.memory["hold"] = 1.0
            self._hold = (self.ee_pos, self.ee_rot @ self.roll.T)
        return Target(self._hold[0], self._hold[1], grip)

    def grasp_phases(self, pre: np.ndarray, handle: np.ndarray, rot: np.ndarray, retreat: np.ndarray) -> Target | None:
        """Door handles: approach the pre-grasp point, insert, close the fingers; when the handle
        slips out during the pull, release (back off to `retreat`) and start again. None while pulling."""
        if self.phase == "approach":
            if self.near(pre, 0.015) and self.settled():
                self.goto("insert")
            return Target(pre, rot, OPEN)
        if self.phase == "insert":
            if self.near(handle, 0.015) or self.timer > 12:
                self.goto("grasp")
            return Target(handle, rot, OPEN, max_step=0.03)
        if self.phase == "grasp":
            if self.timer > 4:
                self.goto("pull")
            return Target(handle, rot, CLOSE)
        if self.phase == "pull" and not self.near(handle, 0.05):
            self.goto("release")  # the handle slipped out of the fingers
        if self.phase == "release":
            if self.timer > 3:
                self.goto("approach")
            return Target(retreat, rot, OPEN)
        return None

    # --- tasks ------------------------------------------------------------------------------
    def _slide_cabinet(self) -> Target:
        """Put the open fingers around the handle, then pull it along +x (the door's slide axis)."""
        handle = self.site("slide_site")
        if self.joint("slide_cabinet") > 0.3:
            return self.hold(OPEN)
        pre = handle + np.array([0.0, -0.12, 0.0])
        if self.phase == "approach":
            if self.near(pre, 0.015) and self.settled():
                self.goto("insert")
            return Target(pre, R_FORWARD, OPEN)
        if self.phase == "insert":
            if self.near(handle, 0.015) or self.timer > 12:
                self.goto("pull")
            return Target(handle, R_FORWARD, OPEN, max_step=0.03)
        # pull: the left finger pushes the handle along the slide axis
        if abs(self.ee_pos[1] - handle[1]) > 0.04 or abs(self.ee_pos[2] - handle[2]) > 0.06:
            self.goto("approach")
        return Target(handle + np.array([0.08, 0.0, 0.0]), R_FORWARD, OPEN, max_step=0.04)

    def _microwave(self) -> Target:
        """Grasp the handle and pull it along the door's arc, re-grasping when it slips."""
        # Grasp the vertical handle 7 cm above its centre: the centre is at the arm's low reach.
        handle = self.site("microhandle_site") + np.array([0.0, 0.0, 0.07])
        angle = self.joint("microwave")
        if angle < -0.65:
            return self.hold(OPEN)
        anchor, axis = self.joint_frame("microwave")
        # Fingers along the door's normal when closed (the microwave stands yawed by 0.3 rad),
        # turning with the door by half its angle.
        rot = rot_z(0.3 + 0.5 * angle) @ R_FORWARD
        approach = rot[:, 2]
        pre = handle - 0.12 * approach
        grasping = self.grasp_phases(pre, handle, rot, retreat=self.ee_pos - 0.05 * approach)
        if grasping is not None:
            return grasping
        # pull along the arc: the handle rotated further open about the hinge axis
        nxt = anchor + rot_axis(axis, -0.15) @ (handle - anchor)
        return Target(nxt, rot, CLOSE, max_step=0.04)

    def _hinge_cabinet(self) -> Target:
        """Right door: fingers around the handle; the finger on the hinge-far side pushes it along the arc."""
        # The handle's lower part: the cabinet hangs at the edge of the arm's reach.
        handle = self.site("hinge_site2") + np.array([0.0, 0.0, -HINGE_DROP])
        angle = self.joint("right_hinge_cabinet")
        if angle > 1.35:
            return self.hold(OPEN)
        anchor, axis = self.joint_frame("right_hinge_cabinet")
        if "yaw" not in self.memory:  # fixed for the episode: the finger far from the hinge pushes
            self.memory["yaw"] = reach_yaw(handle, HINGE_YAW)
        rot = rot_z(self.memory["yaw"]) @ R_FORWARD
        pre = handle - 0.12 * rot[:, 2]  # in line with the fingers
        grasping = self.grasp_phases(pre, handle, rot, retreat=self.ee_pos + np.array([0.0, -0.05, 0.0]))
        if grasping is not None:
            return grasping
        nxt = anchor + rot_axis(axis, 0.2) @ (handle - anchor)
        return Target(nxt, rot, CLOSE, max_step=0.04)

    def _light_switch(self) -> Target:
        """Push the switch lever from its +x side along its arc towards -x."""
        lever = self.site("light_site")
        angle = self.joint("light_switch")
        if angle < -0.6:
            return self.hold(CLOSE)
        anchor, axis = self.joint_frame("light_switch")
        side = np.array([0.045, 0.0, 0.0])
        pre = lever + side + np.array([0.0, -0.1, 0.0])
        if self.phase == "approach":
            if self.near(pre, 0.015) and self.settled():
                self.goto("insert")
            return Target(pre, R_FORWARD, CLOSE)
        if self.phase == "insert":
            if self.near(lever + side, 0.015) or self.timer > 12:
                self.goto("push")
            return Target(lever + side, R_FORWARD, CLOSE, max_step=0.03)
        nxt = anchor + rot_axis(axis, -0.3) @ (lever - anchor)
        return Target(nxt + side * 0.3, R_FORWARD, CLOSE, max_step=0.03)

    def _knob(self) -> Target:
        """Grasp the knob's bar and twist the wrist about the knob axis."""
        name = {"bottom-burner": "2", "top-burner": "4"}[self.env.task]
        # Grasp the bar's front part: deeper, the fingertips would hit the knob's disc.
        knob = self.site(f"knob{name}_site") + np.array([0.0, -0.033, 0.0])
        angle = self.joint(f"knob_Joint_{name}")
        if angle < -0.85:
            return self.hold(OPEN)
        _, axis = self.joint_frame(f"knob_Joint_{name}")
        # Fingers across the bar as it stands now (a re-grasp finds it partly turned).
        tilt = rot_axis(np.array([1.0, 0.0, 0.0]), KNOB_PITCH) @ R_FORWARD
        grasp_rot = tilt @ rot_z(-min(angle, 0.0))
        pre = knob - 0.12 * grasp_rot[:, 2]
        if self.phase == "twist" and (self.timer > 20 or not self.near(knob, 0.03)):
            self.goto("release")  # the bar slipped out of the fingers, or the twist stalled
        if self.phase == "release":
            if self.timer > 3:
                self.goto("approach")
            return Target(knob - 0.08 * grasp_rot[:, 2], grasp_rot, OPEN)
        if self.phase == "approach":
            if self.near(pre, 0.015) and self.settled():
                self.goto("insert")
            return Target(pre, grasp_rot, OPEN)
        if self.phase == "insert":
            if self.near(knob, 0.01) or self.timer > 12:
                self.goto("grasp")
            return Target(knob, grasp_rot, OPEN, max_step=0.03)
        if self.phase == "grasp":
            if self.timer > 4:
                self.goto("twist")
            return Target(knob, grasp_rot, CLOSE)
        # Twist about the fingers' own axis (the last joint; the knob axis up to the pitch):
        # the knob turns negatively about its axis, which points at the robot (-y).
        rot = tilt @ rot_z(-min(angle - 0.3, 0.0))
        return Target(knob, rot, CLOSE, max_step=0.02)
