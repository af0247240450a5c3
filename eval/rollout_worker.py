"""The env side of the evaluation loop (eval/rollout.py): several envs per worker process.

Kept free of torch so a spawned worker starts in about a second instead of importing torch
(~5 s on a busy 2-core machine): it imports only the suite's simulator.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from eval.suites.base import RenderConfig


@dataclass(frozen=True)
class EnvSpec:
    """How a worker builds its envs (picklable)."""

    suite: str
    task: str
    cameras: tuple[str, ...]
    image_size: int
    render: RenderConfig = RenderConfig()

    @property
    def render_version(self) -> str:
        """The render settings' version string (recorded with results, like the demos')."""
        return self.render.version(self.suite)


def make_env(spec: EnvSpec):
    from eval.suites.base import get_suite

    return get_suite(spec.suite).make_env(spec.task, cameras=spec.cameras, image_size=spec.image_size, render=spec.render)


def handle(env, command: str, arg: Any) -> Any:
    """reset(seed) -> Observation (np.random seeded too, as the reference); step(action) -> (obs, reward, done)."""
    if command == "reset":
        np.random.seed(arg)
        return env.reset(int(arg))
    if command == "step":
        observation, reward, done, _ = env.step(arg)
        return observation, float(reward), bool(done)
    raise ValueError(f"unknown command {command!r}")


class EnvHost:
    """The envs of one process. Each env keeps its own `np.random` state, so envs sharing a process
    step exactly as they would alone (the reference seeds the global generator at every reset)."""

    def __init__(self, spec: EnvSpec):
        self.spec = spec
        self.envs: list[Any] = []
        self.random_states: list[Any] = []
        self.grow(1)
        self.info = (self.envs[0].action_dim, self.envs[0].horizon)

    def grow(self, count: int) -> None:
        """Build envs until there are `count` (envs are kept for the next evaluations)."""
        while len(self.envs) < count:
            self.envs.append(make_env(self.spec))
            self.random_states.append(None)

    def run(self, commands: list[tuple[int, str, Any]]) -> list[Any]:
        """[(env index, command, arg)] -> their replies, in order."""
        replies = []
        for index, command, arg in commands:
            if command != "reset":
                np.random.set_state(self.random_states[index])
            replies.append(handle(self.envs[index], command, arg))
            self.random_states[index] = np.random.get_state()
        return replies

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []


def worker(conn, spec: EnvSpec) -> None:
    """Worker process: owns an EnvHost; answers grow / run / close over a pipe; errors go back as text."""
    host = None
    try:
        host = EnvHost(spec)
        conn.send(("ok", host.info))
        while True:
            command, arg = conn.recv()
            if command == "close":
                break
            if command == "grow":
                conn.send(("ok", host.grow(arg)))
            else:
                tag, commands = arg
                conn.send(("ok", (tag, host.run(commands))))
    except EOFError:
        pass
    except Exception:  # report to the main process instead of dying silently
        conn.send(("error", traceback.format_exc()))
    finally:
        if host is not None:
            host.close()
        conn.close()
