"""The seeded evaluation loop: parallel env workers, one batched encoder call per step.

For a base seed `s` (MetaWorld 100, 200, 300), episode `ep` is reset with seed `s + ep` (and
`np.random.seed(s + ep)` in its worker, as the reference code does), so every evaluation of a run
sees the same scenes. Envs live in worker processes (each builds its env from the Suite
interface); at every step the main process gathers the observations of all running episodes,
encodes all their camera frames in ONE encoder call, updates the running `History` and queries the
policy. Nothing here knows which suite it runs.

Reruns are bit-for-bit reproducible on a CPU for the same `num_workers` (the batch composition is
fixed by it; a different worker count can change float rounding in the encoder's matmuls).
Metrics per episode: success at the last step (the reference metric), success at any step, and the
return (score = return / 10 for reward suites).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np
import torch

from eval.features import History, policy_inputs
from eval.rollout_worker import EnvSpec, handle, make_env, worker
from eval.suites.base import Observation

__all__ = ["EnvPool", "EnvSpec", "EpisodeResult", "PolicyAgent", "episode_seeds", "summarize"]


@dataclass
class EpisodeResult:
    seed: int
    success: bool  # at the last step
    success_any: bool  # at any step
    episode_return: float
    length: int


class _LocalEnv:
    """An env in the main process behind the worker protocol (num_workers=0: tests, profiling)."""

    def __init__(self, spec: EnvSpec):
        self.env = make_env(spec)
        self.info = (self.env.action_dim, self.env.horizon)
        self._reply: Any = None

    def send(self, command: str, arg: Any = None) -> None:
        self._reply = handle(self.env, command, arg)

    def recv(self) -> Any:
        return self._reply

    def close(self) -> None:
        self.env.close()


class _RemoteEnv:
    def __init__(self, spec: EnvSpec, context):
        self.conn, child = context.Pipe()
        self.process = context.Process(target=worker, args=(child, spec), daemon=True)
        self.process.start()
        child.close()
        self.info = None

    def send(self, command: str, arg: Any = None) -> None:
        self.conn.send((command, arg))

    def recv(self) -> Any:
        status, payload = self.conn.recv()
        if status != "ok":
            raise RuntimeError(f"env worker failed:\n{payload}")
        return payload

    def close(self) -> None:
        try:
            self.conn.send(("close", None))
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=30)
        if self.process.is_alive():
            self.process.terminate()
        self.conn.close()


class PolicyAgent:
    """Frozen encoder + fused history + BC policy, acting for a batch of episodes at once."""

    def __init__(self, encoder: Any, policy: torch.nn.Module, cameras: Sequence[str], history_window: int, use_proprio: bool):
        self.encoder, self.policy = encoder, policy
        self.cameras = tuple(cameras)
        self.use_proprio = use_proprio
        self.history = History(history_window)

    @torch.inference_mode()
    def _embed(self, observations: Sequence[Observation]) -> list[torch.Tensor]:
        """One encoder call for every camera frame of every episode; split back per camera."""
        frames = np.stack([obs.images[camera] for camera in self.cameras for obs in observations])
        embeddings = self.encoder(self.encoder.preprocess(frames)).float()
        return list(embeddings.split(len(observations)))

    @torch.inference_mode()
    def _act(self, windows: list[torch.Tensor], observations: Sequence[Observation]) -> np.ndarray:
        proprio = None
        if self.use_proprio:
            proprio = torch.from_numpy(np.stack([obs.proprio for obs in observations]).astype(np.float32)).to(windows[0].device)
        x = policy_inputs(windows, proprio)
        expected = getattr(self.policy, "input_dim", x.shape[1])
        if x.shape[1] != expected:
            raise ValueError(f"rollout inputs have {x.shape[1]} dims but the policy was trained on {expected}: the env's "
                             f"proprio ({proprio.shape[1] if proprio is not None else 0} dims) or embeddings differ from the demos'")
        self.policy.eval()
        return self.policy(x).double().cpu().numpy()

    def start(self, observations: Sequence[Observation]) -> np.ndarray:
        return self._act(self.history.reset(self._embed(observations)), observations)

    def step(self, observations: Sequence[Observation], keep: np.ndarray | None = None) -> np.ndarray:
        """Actions for the still-running episodes; `keep` marks which of the previous batch remain."""
        if keep is not None and not keep.all():
            self.history.select(torch.from_numpy(keep))
        return self._act(self.history.push(self._embed(observations)), observations)


class EnvPool:
    """`num_workers` env processes (0: one env in this process) for seeded evaluation rounds."""

    def __init__(self, spec: EnvSpec, num_workers: int = 2):
        self.spec = spec
        if num_workers <= 0:
            self.envs: list[Any] = [_LocalEnv(spec)]
        else:
            context = mp.get_context("spawn")  # fresh EGL contexts; no forked renderer state
            self.envs = [_RemoteEnv(spec, context) for _ in range(num_workers)]
            try:
                for env in self.envs:
                    env.info = env.recv()
            except BaseException:
                self.close()
                raise
        self.action_dim, self.env_horizon = self.envs[0].info

    def evaluate(self, agent: PolicyAgent, seeds: Sequence[int], horizon: int, progress: bool = False) -> list[EpisodeResult]:
        """Run one episode per seed (up to `horizon` steps); results in seed order."""
        with _torch_threads(self.main_threads):
            return self._evaluate(agent, seeds, horizon, progress)

    @property
    def main_threads(self) -> int:
        """Torch threads of the main process while workers render: the cores the workers leave.

        On the shared 2-core sandbox (other jobs holding the cores) a 2-thread ViT-tiny call on two
        64 px frames took 1.5 s against 37 ms with one thread (OpenMP threads waiting for cores)."""
        workers = len(self.envs) if isinstance(self.envs[0], _RemoteEnv) else 0
        return max(1, min(torch.get_num_threads(), (os.cpu_count() or 1) - workers))

    def _evaluate(self, agent: PolicyAgent, seeds: Sequence[int], horizon: int, progress: bool) -> list[EpisodeResult]:
        from tqdm import tqdm

        results: list[EpisodeResult] = []
        bar = tqdm(total=len(seeds), desc=f"eval {self.spec.task}", unit="ep", disable=not progress, leave=False)
        width = len(self.envs)
        for start in range(0, len(seeds), width):
            round_seeds = [int(s) for s in seeds[start : start + width]]
            results.extend(self._round(agent, round_seeds, horizon))
            bar.update(len(round_seeds))
        bar.close()
        return results

    def _round(self, agent: PolicyAgent, seeds: list[int], horizon: int) -> list[EpisodeResult]:
        envs = self.envs[: len(seeds)]
        for env, seed in zip(envs, seeds):
            env.send("reset", seed)
        observations = [env.recv() for env in envs]
        actions = agent.start(observations)
        active = list(range(len(seeds)))
        returns = [0.0] * len(seeds)
        success_any = [False] * len(seeds)
        success_last = [bool(obs.success) for obs in observations]
        lengths = [0] * len(seeds)
        for t in range(horizon):
            for i, action in zip(active, actions):
                envs[i].send("step", np.asarray(action, dtype=np.float64))
            still, keep, next_obs = [], [], []
            for i in active:
                obs, reward, done = envs[i].recv()
                returns[i] += reward
                lengths[i] += 1
                success_last[i] = bool(obs.success)
                success_any[i] = success_any[i] or bool(obs.success)
                running = not done and t + 1 < horizon
                keep.append(running)
                if running:
                    still.append(i)
                    next_obs.append(obs)
            active = still
            if not active:
                break
            actions = agent.step(next_obs, np.asarray(keep))
        return [EpisodeResult(s, success_last[i], success_any[i], returns[i], lengths[i]) for i, s in enumerate(seeds)]

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs = []

    def __enter__(self) -> "EnvPool":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextlib.contextmanager
def _torch_threads(count: int):
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def episode_seeds(base_seed: int, episodes: int) -> list[int]:
    """The reference seeding: episode `ep` of base seed `s` uses `s + ep`."""
    return [base_seed + ep for ep in range(episodes)]


def summarize(results: Sequence[EpisodeResult], metric: str) -> dict[str, Any]:
    """Percent success (last step / any step), mean return, score = return / 10, and the headline `value`."""
    n = len(results)
    success = 100.0 * sum(r.success for r in results) / n
    success_any = 100.0 * sum(r.success_any for r in results) / n
    mean_return = float(np.mean([r.episode_return for r in results]))
    score = mean_return / 10.0
    return {
        "value": success if metric == "success" else score,
        "success": success,
        "success_any": success_any,
        "return": mean_return,
        "score": score,
        "episode_length": float(np.mean([r.length for r in results])),
        "episodes_detail": [asdict(r) for r in results],
    }
