"""Corpus suites: the pre-training corpus' motions in all three simulators, as suites `stp demos` collects.

`metaworld-corpus`, `dmcontrol-corpus` and `kitchen-corpus` wrap a simulator's suite; their tasks
are `{task}:{motion}`:

- `expert`: the suite's expert with the collection's Gaussian action noise (MetaWorld's scripted
  policies, the DMControl sampling planner of eval/suites/experts/planner.py where a vectorised reward
  exists (eval/suites/experts/dmcontrol_costs.py), the kitchen IK waypoint experts);
- `random`: smooth random actions, an AR(1) process in the action box seeded by the episode seed
  (every task, including DMControl domains the suite does not evaluate: cartpole, pendulum, ...).

Control rates differ (MetaWorld 80 Hz, DMControl 50-100 Hz, Kitchen 12.5 Hz), so one recorded frame
is `round(fps / FRAME_RATE)` control steps (the motion acts at every one), and one training frame
interval spans a similar stretch of motion in every part of the corpus. A corpus suite evaluates
nothing (`evaluation_tasks` is empty); which tasks go into the benchmark corpus, away from the
evaluation tasks, is eval/benchmark/'s rule.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from eval.suites.base import Expert, Observation, RenderConfig, Suite, SuiteProtocol, TaskEnv, get_suite, register_suite

MOTIONS = ("expert", "random")
RANDOM_RHO = 0.95  # AR(1) correlation per control step: motions drift over ~20 steps instead of jittering
RANDOM_STD = 0.6  # stationary std in the [-1, 1]-normalised action box


def split_task(task: str) -> tuple[str, str]:
    """`walker-run:random` -> (`walker-run`, `random`)."""
    name, _, motion = task.rpartition(":")
    if not name or motion not in MOTIONS:
        raise KeyError(f"corpus task {task!r}: expected TASK:MOTION with MOTION one of {MOTIONS}")
    return name, motion


class RandomMotion(Expert):
    """Smooth random actions: z <- rho z + sqrt(1 - rho^2) std eps in [-1, 1], mapped to the action box."""

    def __init__(self, env: TaskEnv, rho: float = RANDOM_RHO, std: float = RANDOM_STD):
        self.low, self.high = env.action_low.astype(np.float64), env.action_high.astype(np.float64)
        self.rho, self.std = float(rho), float(std)
        self.reset(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(int(seed) + 104_729)
        self.z = np.clip(self.std * self.rng.standard_normal(self.low.shape), -1.0, 1.0)

    def act(self, observation: Observation) -> np.ndarray:
        eps = self.rng.standard_normal(self.z.shape)
        self.z = np.clip(self.rho * self.z + np.sqrt(1.0 - self.rho**2) * self.std * eps, -1.0, 1.0)
        return (self.low + (self.z + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)


class StridedEnv(TaskEnv):
    """`every` control steps of `base` per recorded frame; the bound motion (`driver`) acts at each of them."""

    def __init__(self, base: TaskEnv, task: str, every: int):
        self.base, self.task, self.every = base, task, int(every)
        self.cameras, self.image_size = base.cameras, base.image_size
        self.action_low, self.action_high = base.action_low, base.action_high
        self.horizon = max(1, base.horizon // self.every)
        self.fps = max(1, int(round(base.fps / self.every)))  # the recorded frame rate (datasets' fps)
        self.native_fps = base.fps
        self.driver: Expert | None = None

    def reset(self, seed: int) -> Observation:
        return self.base.reset(seed)

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, dict[str, Any]]:
        observation, total, done, info = self.base.step(action)
        for _ in range(self.every - 1):
            if done:
                break
            observation, reward, done, info = self.base.step(self.driver.act(observation))
            total += reward
        return observation, total, done, info

    def close(self) -> None:
        self.base.close()


class _Bound(Expert):
    """The motion seen from the strided env: the same expert, acting on the recorded frames' steps."""

    def __init__(self, motion: Expert):
        self.motion = motion

    def reset(self, seed: int) -> None:
        self.motion.reset(seed)

    def act(self, observation: Observation) -> np.ndarray:
        return self.motion.act(observation)


class CorpusSuite(Suite):
    """A simulator's suite seen as corpus motions (subclasses name `base` and `frame_rate`)."""

    base: str
    frame_rate: float  # recorded frames per simulated second (at most the control rate)
    evaluation_tasks: tuple[str, ...] = ()

    def base_suite(self) -> Suite:
        return get_suite(self.base)

    def base_tasks(self) -> tuple[str, ...]:
        return self.base_suite().available_tasks()

    def has_expert(self, task: str) -> bool:
        return True

    def available_tasks(self) -> tuple[str, ...]:
        return tuple(f"{t}:{m}" for t in self.base_tasks() for m in MOTIONS if m == "random" or self.has_expert(t))

    def make_base_env(self, task: str, cameras, image_size: int, render: RenderConfig) -> TaskEnv:
        return self.base_suite().make_env(task, cameras=cameras, image_size=image_size, render=render)

    def make_env(self, task: str, cameras: tuple[str, ...] | None = None, image_size: int = 112,
                 render: RenderConfig = RenderConfig()) -> TaskEnv:
        name, _ = split_task(task)
        base = self.make_base_env(name, cameras, image_size, render)
        return StridedEnv(base, task, every=max(1, round(base.fps / self.frame_rate)))

    def make_expert(self, env: TaskEnv, action_noise: float = 0.0) -> Expert:
        if not isinstance(env, StridedEnv):
            raise TypeError(f"a corpus motion needs the corpus suite's env, got {type(env).__name__}")
        _, motion = split_task(env.task)
        if motion == "random":
            env.driver = RandomMotion(env.base)
        else:
            env.driver = self.base_suite().make_expert(env.base, action_noise=action_noise)
        return _Bound(env.driver)

    def protocol(self, profile: str = "cpu") -> SuiteProtocol:
        """The simulator's protocol (cameras, image size, render settings), with no evaluation tasks and none of its
        demo recipe (expert choice, noise, DART labels): the corpus' motions are its experts, and it records what ran."""
        return dataclasses.replace(self.base_suite().protocol(profile), suite=self.name, tasks=(), demo_expert="",
                                   demo_action_noise=0.0, demo_noise_free_labels=False)


@register_suite("metaworld-corpus")
class MetaWorldCorpus(CorpusSuite):
    name, base, frame_rate = "metaworld-corpus", "metaworld", 40.0  # 80 Hz control: 2 steps per frame


# dm_control domains the DMControl suite does not evaluate (random motions only: no vectorised reward).
DMCONTROL_DOMAIN_TASKS = (
    "cartpole-swingup", "pendulum-swingup", "acrobot-swingup", "hopper-stand", "hopper-hop", "ball_in_cup-catch",
    "point_mass-easy", "fish-swim", "swimmer-swimmer6", "manipulator-bring_ball",
)


@register_suite("dmcontrol-corpus")
class DMControlCorpus(CorpusSuite):
    name, base, frame_rate = "dmcontrol-corpus", "dmcontrol", 25.0  # 50-100 Hz control: 2-4 steps per frame

    def base_tasks(self) -> tuple[str, ...]:
        return self.base_suite().available_tasks() + DMCONTROL_DOMAIN_TASKS

    def has_expert(self, task: str) -> bool:
        from eval.suites.experts.dmcontrol_costs import DOMAIN_TASKS

        return task in DOMAIN_TASKS

    def make_base_env(self, task: str, cameras, image_size: int, render: RenderConfig) -> TaskEnv:
        from eval.suites.dmcontrol import DMControlEnv

        return DMControlEnv(task, cameras=tuple(cameras or ("0",)), image_size=image_size, render=render)


@register_suite("kitchen-corpus")
class KitchenCorpus(CorpusSuite):
    name, base, frame_rate = "kitchen-corpus", "kitchen", 12.5  # 12.5 Hz control: every step recorded
