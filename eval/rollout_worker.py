"""The env side of the evaluation loop (eval/rollout.py): several envs per worker process.

A worker imports only the suite's simulator at start (about a second, against ~5 s for torch on a
busy 2-core machine). When the pool hands it a CPU encoder (`EnvHost.set_encoder`), it also embeds
the frames it renders, one encoder call per command batch, and sends embeddings instead of frames:
each core then renders and encodes its own envs, and the main process only runs the policy.
"""

from __future__ import annotations

import dataclasses
import pickle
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


def embed_frames(encoder: Any, observations: list, cameras: tuple[str, ...]) -> list:
    """One encoder call for every camera frame of every observation; (B, D) float32 tensors per camera.
    The same call in a worker and in the main process (eval.rollout.PolicyAgent.embed)."""
    import torch  # here, not at module level: a worker without an encoder never imports it

    if hasattr(encoder, "embed_observations"):  # a control row (eval/controls.py): the state, a constant or pixels
        return encoder.embed_observations(observations, cameras)
    frames = np.stack([obs.images[camera] for camera in cameras for obs in observations])
    with torch.inference_mode():
        embeddings = encoder(encoder.preprocess(frames)).float()
    return list(embeddings.split(len(observations)))


class EnvHost:
    """The envs of one process. Each env keeps its own `np.random` state, so envs sharing a process
    step exactly as they would alone (the reference seeds the global generator at every reset)."""

    def __init__(self, spec: EnvSpec):
        self.spec = spec
        self.envs: list[Any] = []
        self.random_states: list[Any] = []
        self.encoder = None
        self.grow(1)
        self.info = (self.envs[0].action_dim, self.envs[0].horizon)

    def grow(self, count: int) -> None:
        """Build envs until there are `count` (envs are kept for the next evaluations)."""
        while len(self.envs) < count:
            self.envs.append(make_env(self.spec))
            self.random_states.append(None)

    def set_encoder(self, payload: bytes | None) -> None:
        """A pickled frozen encoder (or None: send frames, the main process encodes). One torch thread:
        every worker has a core of its own."""
        self.encoder = None
        if payload is not None:
            import torch

            torch.set_num_threads(1)
            self.encoder = pickle.loads(payload)

    def run(self, commands: list[tuple[int, str, Any, bool]]) -> tuple[list[Any], Any]:
        """[(env index, command, arg, keep frames)] -> (their replies in order, embeddings).

        With an encoder: embeddings (cameras, len(commands), D) float32 from one encoder call over the
        replies' frames, and frames dropped from the replies that do not keep them; else None."""
        replies = []
        for index, command, arg, _ in commands:
            if command != "reset":
                np.random.set_state(self.random_states[index])
            replies.append(handle(self.envs[index], command, arg))
            self.random_states[index] = np.random.get_state()
        if self.encoder is None or not replies:
            return replies, None
        observations = [r if command == "reset" else r[0] for r, (_, command, _, _) in zip(replies, commands)]
        embeddings = np.stack([e.numpy() for e in embed_frames(self.encoder, observations, self.spec.cameras)])
        for i, (_, command, _, keep) in enumerate(commands):
            if not keep:
                light = dataclasses.replace(observations[i], images={})
                replies[i] = light if command == "reset" else (light, *replies[i][1:])
        return replies, embeddings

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
            elif command == "encoder":
                conn.send(("ok", host.set_encoder(arg)))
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
