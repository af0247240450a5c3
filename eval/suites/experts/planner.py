"""Sampling-based MPC on the true simulator: the DMControl demonstrator.

Predictive sampling (Howell et al. 2022, "Predictive Sampling: Real-time Behaviour Synthesis with
MuJoCo"), optionally MPPI-style averaging: a nominal plan is `num_knots` control vectors spread
evenly over `horizon` control steps and linearly interpolated between them. At every env step,
K-1 noisy copies of the nominal (Gaussian noise on the knots, clipped to the action bounds) and
the nominal itself are simulated from the env's current physics state with `mujoco.rollout`
(C threads, one MjData per thread); each candidate's objective is the sum over the horizon of the
task's dm_control reward, computed vectorised over all rollout states (eval/suites/experts/dmcontrol_costs.py),
plus a planning bonus where the reward is sparse, minus optional control and smoothness costs.
"ps" keeps the best candidate, "mppi" takes the exp-weighted average. The first control of the
plan is applied to the real env, then the plan is shifted by one step (warm start).

`benchmarks/expert.py returns` measures the experts' real-env returns, seconds per episode and
action smoothness; `benchmarks/expert.py cost` the planner's cost per control step.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import os
from dataclasses import dataclass, field

import mujoco
import mujoco.rollout
import numpy as np

from eval.suites.experts.dmcontrol_costs import TaskReward
from eval.suites.base import Expert, Observation

log = logging.getLogger(__name__)


@dataclass
class PlannerConfig:
    """One task's planner settings (configs/experts/dmcontrol.yaml)."""

    num_samples: int = 32  # K candidate plans per iteration, the nominal included
    horizon: int = 20  # H control steps
    num_knots: int = 4  # control vectors, linearly interpolated over the horizon
    noise_std: float = 0.5  # Gaussian noise on the knots (actions lie in [-1, 1])
    iterations: int = 1  # planning iterations per env step
    warmup_iterations: int = 10  # iterations at the first step of an episode
    timestep_scale: int = 1  # plan with a k-times larger physics timestep (k divides the substeps)
    method: str = "ps"  # "ps": keep the best candidate; "mppi": exp-weighted average
    temperature: float = 0.1  # mppi: in units of the candidates' objective range
    control_cost: float = 0.0  # weight of sum |a|^2 over the horizon
    smoothness_cost: float = 0.0  # weight of sum |a_t - a_{t-1}|^2 (from the last applied action)

    def validate(self) -> None:
        if self.num_samples < 2 or self.horizon < 1 or self.iterations < 1 or self.warmup_iterations < 1:
            raise ValueError("num_samples >= 2, horizon >= 1, iterations >= 1 and warmup_iterations >= 1 are required")
        if not 1 <= self.num_knots <= self.horizon:
            raise ValueError(f"num_knots must be in [1, horizon={self.horizon}], got {self.num_knots}")
        if self.method not in ("ps", "mppi"):
            raise ValueError(f"method must be 'ps' or 'mppi', got {self.method!r}")
        if self.timestep_scale < 1 or self.noise_std < 0 or self.temperature <= 0:
            raise ValueError("timestep_scale >= 1, noise_std >= 0 and temperature > 0 are required")


@dataclass
class DMControlExpertsConfig:
    """Planner settings per task (field = task name with '_' for '-'); `nthread` 0 = one rollout thread per core."""

    nthread: int = 0
    finger_spin: PlannerConfig = field(default_factory=PlannerConfig)
    reacher_easy: PlannerConfig = field(default_factory=PlannerConfig)
    reacher_hard: PlannerConfig = field(default_factory=PlannerConfig)
    cheetah_run: PlannerConfig = field(default_factory=PlannerConfig)
    walker_stand: PlannerConfig = field(default_factory=PlannerConfig)
    walker_walk: PlannerConfig = field(default_factory=PlannerConfig)

    def task(self, task: str) -> PlannerConfig:
        """The settings of `task` ("walker-walk")."""
        name = task.replace("-", "_")
        if name == "nthread" or not hasattr(self, name):
            raise KeyError(f"configs/experts/dmcontrol.yaml has no settings for task {task!r}")
        return getattr(self, name)

    def validate(self) -> None:
        if self.nthread < 0:
            raise ValueError(f"nthread must be >= 0, got {self.nthread}")
        for item in dataclasses.fields(self):
            if item.name != "nthread":
                try:
                    getattr(self, item.name).validate()
                except ValueError as error:
                    raise ValueError(f"{item.name}: {error}") from None


def load_experts_config(overrides: tuple[str, ...] | list[str] = ()) -> DMControlExpertsConfig:
    from stp.config import load_config

    return load_config(DMControlExpertsConfig, "experts/dmcontrol", list(overrides))


def interpolation_matrix(horizon: int, num_knots: int) -> np.ndarray:
    """(H, num_knots) weights: controls (H, nu) = W @ knots (piecewise-linear, knots at even times)."""
    if num_knots == 1:
        return np.ones((horizon, 1))
    knot_times = np.linspace(0.0, horizon - 1, num_knots)
    weights = np.zeros((horizon, num_knots))
    for k in range(num_knots):
        unit = np.zeros(num_knots)
        unit[k] = 1.0
        weights[:, k] = np.interp(np.arange(horizon), knot_times, unit)
    return weights


class SamplingPlanner:
    """Predictive sampling / MPPI over piecewise-linear plans on `mujoco.rollout` (see the module docstring)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        reward: TaskReward,
        config: PlannerConfig,
        n_sub_steps: int,
        nthread: int = 0,
        seed: int = 0,
    ):
        config.validate()
        if n_sub_steps % config.timestep_scale:
            raise ValueError(f"timestep_scale {config.timestep_scale} must divide the {n_sub_steps} physics steps per control step")
        self.config = config
        self.model = copy.copy(model)  # a private copy: the planning timestep may differ from the env's
        self.model.opt.timestep *= config.timestep_scale
        self.n_sub = n_sub_steps // config.timestep_scale
        self.reward = reward
        self.nthread = (os.cpu_count() or 1) if nthread == 0 else nthread
        # nthread 1: roll out on the calling thread; otherwise a C thread pool with one MjData per thread.
        self.rollout = mujoco.rollout.Rollout(nthread=0 if self.nthread == 1 else self.nthread)
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.low = model.actuator_ctrlrange[:, 0].copy()
        self.high = model.actuator_ctrlrange[:, 1].copy()
        self.weights = interpolation_matrix(config.horizon, config.num_knots)
        self.shift_weights = self._shift_matrix()
        self.nq, self.nv = model.nq, model.nv
        self.rng = np.random.default_rng(seed)
        self.plan = np.zeros((config.num_knots, model.nu))
        self.last_action = np.zeros(model.nu)
        self.steps = 0

    def _shift_matrix(self) -> np.ndarray:
        """(num_knots, num_knots): knots of the plan one control step later (the end value held)."""
        config = self.config
        if config.num_knots == 1:
            return np.ones((1, 1))
        knot_times = np.linspace(0.0, config.horizon - 1, config.num_knots)
        shifted = np.minimum(knot_times + 1.0, config.horizon - 1)
        shift = np.zeros((config.num_knots, config.num_knots))
        for k in range(config.num_knots):
            unit = np.zeros(config.num_knots)
            unit[k] = 1.0
            shift[:, k] = np.interp(shifted, knot_times, unit)
        return shift

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.plan = np.zeros_like(self.plan)
        self.last_action = np.zeros_like(self.last_action)
        self.steps = 0

    def simulate(self, knots: np.ndarray, state: np.ndarray, warmstart: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Roll out candidate knots (K, num_knots, nu) from `state`; returns (rewards (K, H), controls (K, H, nu)).

        rewards[:, k] is the task reward at the state after control step k. mujoco.rollout records
        sensors as computed at the start of each physics step, i.e. of the previous state, so the
        sensors of a state are read one physics step later (one extra step is simulated for the last).
        """
        controls = np.einsum("hk,bku->bhu", self.weights, knots)
        physics_controls = np.repeat(controls, self.n_sub, axis=1)
        physics_controls = np.concatenate([physics_controls, physics_controls[:, -1:]], axis=1)
        states, sensordata = self.rollout.rollout(
            self.model,
            self.datas,
            state[None],
            physics_controls,
            initial_warmstart=None if warmstart is None else warmstart[None],
        )
        after = np.arange(1, self.config.horizon + 1) * self.n_sub - 1  # state index after each control step
        qpos = states[:, after, 1 : 1 + self.nq]
        qvel = states[:, after, 1 + self.nq : 1 + self.nq + self.nv]
        sensors = sensordata[:, after + 1]
        return self.reward(qpos, qvel, sensors) + self.reward.planning_bonus(qpos, qvel, sensors), controls

    def objective(self, rewards: np.ndarray, controls: np.ndarray) -> np.ndarray:
        config = self.config
        value = rewards.sum(axis=1)
        if config.control_cost:
            value -= config.control_cost * np.square(controls).sum(axis=(1, 2))
        if config.smoothness_cost:
            previous = np.concatenate([np.broadcast_to(self.last_action, controls[:, :1].shape), controls[:, :-1]], axis=1)
            value -= config.smoothness_cost * np.square(controls - previous).sum(axis=(1, 2))
        return value

    def action(self, state: np.ndarray, warmstart: np.ndarray | None = None) -> np.ndarray:
        """Improve the plan from `state`, return its first control, shift the plan one step."""
        config = self.config
        iterations = config.warmup_iterations if self.steps == 0 else config.iterations
        for _ in range(iterations):
            noise = self.rng.standard_normal((config.num_samples - 1,) + self.plan.shape) * config.noise_std
            candidates = np.concatenate([self.plan[None], np.clip(self.plan + noise, self.low, self.high)])
            rewards, controls = self.simulate(candidates, state, warmstart)
            value = self.objective(rewards, controls)
            if config.method == "ps":
                self.plan = candidates[int(np.argmax(value))]
            else:
                spread = max(float(value.max() - value.min()), 1e-9)
                weights = np.exp((value - value.max()) / (config.temperature * spread))
                self.plan = np.einsum("b,bku->ku", weights / weights.sum(), candidates)
        action = np.clip(self.weights[0] @ self.plan, self.low, self.high)
        self.plan = self.shift_weights @ self.plan
        self.last_action = action
        self.steps += 1
        return action

    def close(self) -> None:
        if self.rollout is not None:
            self.rollout.close()
            self.rollout = None


class PlanningExpert(Expert):
    """The planner bound to a DMControlEnv: plans from the env's physics state at every step."""

    def __init__(self, env, action_noise: float = 0.0, config: PlannerConfig | None = None, nthread: int | None = None):
        if config is None or nthread is None:
            experts = load_experts_config()
            config = experts.task(env.task) if config is None else config
            nthread = experts.nthread if nthread is None else nthread
        self.env = env
        self.config = config
        self.nthread = nthread
        self.action_noise = float(action_noise)
        self.planner: SamplingPlanner | None = None
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        """Rebuild the planning model from the env's (per-episode model changes: reacher's target)."""
        if self.planner is not None:
            self.planner.close()
        model = self.env.physics.model.ptr
        self.planner = SamplingPlanner(
            model, TaskReward(self.env.task, model), self.config, self.env.n_sub_steps, self.nthread, seed
        )
        self.rng = np.random.default_rng(seed + 1_000_003)

    def act(self, observation: Observation | None = None) -> np.ndarray:
        if self.planner is None:
            raise RuntimeError("PlanningExpert.reset(seed) must be called after env.reset(seed)")
        warmstart = self.env.physics.data.ptr.qacc_warmstart.copy()
        action = self.planner.action(self.env.physics_state(), warmstart)
        self.label = np.clip(action, self.env.action_low, self.env.action_high).astype(np.float32)
        if self.action_noise:
            action = action + self.action_noise * self.rng.standard_normal(action.shape)
        return np.clip(action, self.env.action_low, self.env.action_high).astype(np.float32)

    def close(self) -> None:
        if self.planner is not None:
            self.planner.close()
            self.planner = None
