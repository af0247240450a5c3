"""The env side of the evaluation loop (eval/rollout.py): one env per worker process.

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
    """How a worker builds its env (picklable)."""

    suite: str
    task: str
    cameras: tuple[str, ...]
    image_size: int
    render: RenderConfig = RenderConfig()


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


def worker(conn, spec: EnvSpec) -> None:
    """Worker process: owns one env; answers reset / step / close over a pipe; errors go back as text."""
    env = None
    try:
        env = make_env(spec)
        conn.send(("ok", (env.action_dim, env.horizon)))
        while True:
            command, arg = conn.recv()
            if command == "close":
                break
            conn.send(("ok", handle(env, command, arg)))
    except EOFError:
        pass
    except Exception:  # report to the main process instead of dying silently
        conn.send(("error", traceback.format_exc()))
    finally:
        if env is not None:
            env.close()
        conn.close()
