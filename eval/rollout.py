"""The seeded evaluation loop: env worker processes with several envs each, all episodes at once.

For a base seed `s` (MetaWorld 100, 200, 300), episode `ep` is reset with seed `s + ep` (and
`np.random.seed(s + ep)` for its env, as the reference code does), so every evaluation of a run
sees the same scenes. Nothing here knows which suite it runs.

Scheduling. An evaluation of E episodes uses `min(E, max_envs)` env slots, so by default every
episode runs at once (no rounds of `num_workers`, no idle last round); when there are more episodes
than slots, a slot that finishes takes the next seed. Slot `i` is in group `i % groups` and lives
in worker `(i // groups) % num_workers`, so each group spans every worker. Groups take turns: the
main process works on group A while the workers step group B.

Where frames are encoded. A CPU encoder is pickled to every worker at the start of an evaluation
and each worker embeds the frames it rendered (one encoder call per worker and step, one torch
thread each): every core renders and encodes its own envs, slot i in worker i % num_workers, and
only embeddings cross the pipe; the groups are then one (the main process runs only the policy).
A GPU encoder (or one that cannot be pickled) stays in the main process, which encodes each
group's frames in one call while the workers render the other group.

Determinism. The policy's batches are "the running episodes of one group, in slot order"; the
encoder's are the same in the main process and "those of one worker" in workers. Both
are fixed by (episodes, max_envs, groups[, num_workers]), not by timing (the main process receives
groups in a fixed order; each env keeps its own np.random state). So reruns of a configuration are
bit-for-bit identical; another worker count can change the encoder's batches and so the float
rounding. `EnvPool.schedule(E)` states what the batches depend on; bc.py records it with the
results. Metrics per episode: success at the last step (the reference metric), success at any
step, and the return (its score on 0-100 is the protocol's: `SuiteProtocol.normalised_score`).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import multiprocessing as mp
import os
import pickle
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Sequence

import numpy as np
import torch

from eval.features import policy_inputs
from eval.rollout_worker import EnvHost, EnvSpec, embed_frames, worker
from eval.suites.base import Observation

__all__ = ["EnvPool", "EnvSpec", "EpisodeResult", "PolicyAgent", "episode_seeds", "summarize"]

log = logging.getLogger(__name__)

MAX_ENVS = 10  # env slots of one evaluation (memory: ~140 MB per MetaWorld env, ~350 MB per kitchen env)
GROUPS = 2  # env groups that take turns between the workers and the encoder


@dataclass
class EpisodeResult:
    seed: int
    success: bool  # at the last step
    success_any: bool  # at any step
    episode_return: float
    length: int
    # camera -> (T + 1, H, W, 3) uint8 frames (reset + every step), for `record_episodes` only.
    frames: dict[str, np.ndarray] | None = field(default=None, compare=False, repr=False)


class _LocalHost:
    """The envs in the main process behind the worker protocol (num_workers=0: tests, profiling)."""

    def __init__(self, spec: EnvSpec):
        self.host = EnvHost(spec)
        self.info = self.host.info
        self._replies: collections.deque = collections.deque()

    def send(self, command: str, arg: Any = None) -> None:
        if command == "grow":
            self._replies.append(self.host.grow(arg))
        elif command == "encoder":
            self._replies.append(None)  # the envs share this process: the agent encodes
        else:
            self._replies.append((arg[0], self.host.run(arg[1])))

    def recv(self) -> Any:
        return self._replies.popleft()

    def close(self) -> None:
        self.host.close()


class _RemoteHost:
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


def _on_cpu(module: Any) -> bool:
    parameters = getattr(module, "parameters", None)
    return parameters is None or all(p.device.type == "cpu" for p in parameters())


class PolicyAgent:
    """Frozen encoder + fused history + BC policy, acting for a batch of episodes at once."""

    def __init__(self, encoder: Any, policy: torch.nn.Module, cameras: Sequence[str], history_window: int, use_proprio: bool):
        if history_window < 1:
            raise ValueError(f"history window must be >= 1, got {history_window}")
        self.encoder, self.policy = encoder, policy
        self.cameras = tuple(cameras)
        self.use_proprio = use_proprio
        self.history_window = history_window

    def embed(self, observations: Sequence[Observation]) -> list[torch.Tensor]:
        """One encoder call for every camera frame of every episode; (B, D) per camera."""
        return embed_frames(self.encoder, observations, self.cameras)

    @torch.inference_mode()
    def act(self, windows: list[torch.Tensor], observations: Sequence[Observation]) -> np.ndarray:
        """Actions (B, A) from the (B, k, D) history window of each camera."""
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


class _Episode:
    """One running episode: its slot, metrics, last observation and history window (k, D) per camera."""

    def __init__(self, index: int, seed: int, record: bool):
        self.index, self.seed = index, seed
        self.episode_return, self.length = 0.0, 0
        self.success_last = self.success_any = False
        self.observation: Observation | None = None
        self.windows: list[torch.Tensor] = []
        self.frames: list[dict[str, np.ndarray]] | None = [] if record else None

    def observe(self, observation: Observation) -> None:
        self.observation = observation
        self.success_last = bool(observation.success)
        if self.frames is not None:
            self.frames.append(observation.images)

    def result(self) -> EpisodeResult:
        frames = None
        if self.frames is not None:
            frames = {camera: np.stack([f[camera] for f in self.frames]) for camera in self.frames[0]}
        return EpisodeResult(self.seed, self.success_last, self.success_any, self.episode_return, self.length, frames)


class EnvPool:
    """`num_workers` env processes (0: the envs in this process) for seeded evaluations.

    Envs are built on first need (`min(episodes, max_envs)` in all) and kept for later evaluations."""

    def __init__(self, spec: EnvSpec, num_workers: int = 2, max_envs: int = MAX_ENVS, groups: int = GROUPS,
                 encode_in_workers: bool = True):
        if max_envs < 1 or groups < 1:
            raise ValueError(f"max_envs and groups must be >= 1, got {max_envs} and {groups}")
        self.spec, self.max_envs, self.groups = spec, int(max_envs), int(groups)
        self.encode_in_workers = bool(encode_in_workers)  # False: the main process encodes (benchmarks/rollout.py compares)
        self.remote = num_workers > 0
        if not self.remote:
            self.hosts: list[Any] = [_LocalHost(spec)]
        else:
            context = mp.get_context("spawn")  # fresh EGL contexts; no forked renderer state
            self.hosts = [_RemoteHost(spec, context) for _ in range(num_workers)]
            try:
                for host in self.hosts:
                    host.info = host.recv()
            except BaseException:
                self.close()
                raise
        self.action_dim, self.env_horizon = self.hosts[0].info
        self._envs_per_host = [1] * len(self.hosts)
        self.encode_in = "workers" if self.remote and self.encode_in_workers else "main"  # of the last evaluation (a GPU encoder stays in main)
        self._shipped: Any = None  # the frozen encoder the workers hold (kept referenced, so `is` cannot see a new one)

    def schedule(self, episodes: int) -> dict[str, Any]:
        """What an evaluation's float rounding depends on (encoder / policy batch composition)."""
        schedule = {
            "envs": min(episodes, self.max_envs),
            "groups": self.active_groups,
            "batches": "running episodes of env slot group (slot % groups), slot order; slot i runs episodes i, then the next free",
            "encoder": self.encode_in,
            "torch_threads": self.main_threads if self.encode_in == "main" else 1,
            "render": self.spec.render_version,
        }
        if self.encode_in == "workers":
            schedule["encoder_batches"] = "the running episodes of one worker (slot i in worker i % workers), slot order"
            schedule["workers"] = len(self.hosts)
        return schedule

    def evaluate(self, agent: PolicyAgent, seeds: Sequence[int], horizon: int, progress: bool = False,
                 record_episodes: int = 0) -> list[EpisodeResult]:
        """Run one episode per seed (up to `horizon` steps); results in seed order.

        `record_episodes=k` also returns the camera frames of the first k episodes (results unchanged)."""
        self._ship_encoder(agent.encoder)
        with _torch_threads(self.main_threads):
            return self._evaluate(agent, [int(s) for s in seeds], horizon, progress, record_episodes)

    def _ship_encoder(self, encoder: Any) -> None:
        """Hand the workers a copy of a CPU encoder: once for a frozen one, at every evaluation for one being
        fine-tuned (its weights change between evaluations)."""
        frozen = not any(p.requires_grad for p in getattr(encoder, "parameters", lambda: [])())
        if frozen and encoder is self._shipped:
            return
        payload = None
        if self.remote and self.encode_in_workers and _on_cpu(encoder):
            try:
                payload = pickle.dumps(encoder)
            except Exception as error:  # e.g. a user module holding a lambda: encode in the main process
                log.warning("the encoder cannot be pickled (%s); encoding in the main process", error)
        for host in self.hosts:
            host.send("encoder", payload)
        for host in self.hosts:
            host.recv()
        self.encode_in = "workers" if payload is not None else "main"
        self._shipped = encoder if frozen else None

    @property
    def active_groups(self) -> int:
        """Env groups taking turns: one when the workers encode (the main process has only the policy to run,
        nothing worth overlapping, and one batch per worker encodes faster than two halves)."""
        return 1 if self.encode_in == "workers" else self.groups

    @property
    def main_threads(self) -> int:
        """Torch threads of the main process while workers render: the cores the workers leave.

        On the shared 2-core sandbox (other jobs holding the cores) a 2-thread ViT-tiny call on two
        64 px frames took 1.5 s against 37 ms with one thread (OpenMP threads waiting for cores)."""
        workers = len(self.hosts) if self.remote else 0
        return max(1, min(torch.get_num_threads(), (os.cpu_count() or 1) - workers))

    def _host(self, slot: int) -> int:
        return (slot // self.active_groups) % len(self.hosts)

    def _places(self, slots: int) -> list[tuple[int, int]]:
        """(host, env index in that host) of each env slot."""
        hosts = [self._host(s) for s in range(slots)]
        return [(h, hosts[:s].count(h)) for s, h in enumerate(hosts)]

    def _grow(self, slots: int) -> None:
        need = [0] * len(self.hosts)
        for slot in range(slots):
            need[self._host(slot)] += 1
        grown = [h for h, host in enumerate(self.hosts) if need[h] > self._envs_per_host[h]]
        for h in grown:
            self.hosts[h].send("grow", need[h])
        for h in grown:
            self.hosts[h].recv()
            self._envs_per_host[h] = need[h]

    def _evaluate(self, agent: PolicyAgent, seeds: list[int], horizon: int, progress: bool, record: int) -> list[EpisodeResult]:
        from stp.progress import bar as progress_bar

        slots, groups = min(len(seeds), self.max_envs), self.active_groups
        self._grow(slots)
        place = self._places(slots)
        group_slots = [[s for s in range(slots) if s % groups == g] for g in range(groups)]
        bar = progress_bar(total=len(seeds), desc=f"eval {self.spec.task}", unit="ep", progress=progress, leave=False)
        results: list[EpisodeResult | None] = [None] * len(seeds)
        running: dict[int, _Episode] = {}  # slot -> its episode
        next_episode = 0
        commands: list[dict[int, tuple[str, Any]]] = [{} for _ in range(groups)]  # group -> slot -> command
        for slot in range(slots):
            running[slot] = _Episode(next_episode, seeds[next_episode], next_episode < record)
            commands[slot % groups][slot] = ("reset", seeds[next_episode])
            next_episode += 1
        in_flight: list[list[tuple[int, list[int]]]] = [[] for _ in range(groups)]
        for group in range(groups):
            in_flight[group] = self._send(group, commands[group], place, running)
        while any(in_flight):
            for group in range(groups):
                if not in_flight[group]:
                    continue
                replies, embeddings = self._receive(group, in_flight[group])
                todo: dict[int, tuple[str, Any]] = {}
                active, fresh = [], []
                for slot in group_slots[group]:
                    if slot not in replies:
                        continue
                    episode, reply = running[slot], replies[slot]
                    if episode.observation is None:  # a reset reply
                        episode.observe(reply)
                        active.append(slot)
                        fresh.append(True)
                        continue
                    observation, reward, done = reply
                    episode.episode_return += reward
                    episode.length += 1
                    episode.observe(observation)
                    episode.success_any = episode.success_any or episode.success_last
                    if not done and episode.length < horizon:
                        active.append(slot)
                        fresh.append(False)
                        continue
                    results[episode.index] = episode.result()
                    bar.update(1)
                    del running[slot]
                    if next_episode < len(seeds):
                        running[slot] = _Episode(next_episode, seeds[next_episode], next_episode < record)
                        todo[slot] = ("reset", seeds[next_episode])
                        next_episode += 1
                if active:
                    episodes = [running[slot] for slot in active]
                    actions = self._act(agent, episodes, fresh, [embeddings[slot] for slot in active] if embeddings else None)
                    for slot, action in zip(active, actions):
                        todo[slot] = ("step", np.asarray(action, dtype=np.float64))
                in_flight[group] = self._send(group, dict(sorted(todo.items())), place, running)
        bar.close()
        return results  # type: ignore[return-value]

    @staticmethod
    def _act(agent: PolicyAgent, episodes: list[_Episode], fresh: list[bool], embedded: list[np.ndarray] | None) -> np.ndarray:
        """The group's embeddings (from the workers, or one encoder call here); new episodes start their window."""
        observations = [e.observation for e in episodes]
        if embedded is None:
            embeddings = agent.embed(observations)
        else:  # (cameras, D) per episode -> (B, D) per camera
            embeddings = list(torch.from_numpy(np.stack(embedded, axis=1)))
        k = agent.history_window
        for i, (episode, new) in enumerate(zip(episodes, fresh)):
            if new:
                episode.windows = [e[i][None].repeat(k, 1) for e in embeddings]
            else:
                episode.windows = [torch.cat([w[1:], e[i][None]]) for w, e in zip(episode.windows, embeddings)]
        windows = [torch.stack([e.windows[c] for e in episodes]) for c in range(len(agent.cameras))]
        return agent.act(windows, observations)

    def _send(self, group: int, commands: dict[int, tuple[str, Any]], place, running: dict[int, _Episode]) -> list[tuple[int, list[int]]]:
        """One message per host holding commands of this group; returns (host, slots) awaiting replies.
        Frames come back only for recorded episodes when the workers encode."""
        per_host: dict[int, list[int]] = {}
        for slot in commands:
            per_host.setdefault(place[slot][0], []).append(slot)
        for host, slots in per_host.items():
            self.hosts[host].send("run", (group, [(place[s][1], *commands[s], running[s].frames is not None) for s in slots]))
        return sorted(per_host.items())

    def _receive(self, group: int, waiting: list[tuple[int, list[int]]]) -> tuple[dict[int, Any], dict[int, np.ndarray]]:
        """slot -> reply, and slot -> (cameras, D) embedding when the workers encode."""
        replies, embeddings = {}, {}
        for host, slots in waiting:
            tag, (payload, embedded) = self.hosts[host].recv()
            assert tag == group, f"host {host} answered group {tag}, expected {group}"
            replies.update(zip(slots, payload))
            if embedded is not None:
                embeddings.update(zip(slots, np.swapaxes(embedded, 0, 1)))
        return replies, embeddings

    def close(self) -> None:
        for host in self.hosts:
            host.close()
        self.hosts = []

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


def summarize(results: Sequence[EpisodeResult], metric: str, score: Callable[[float], float]) -> dict[str, Any]:
    """Percent success (last step / any step), mean return, the protocol's `score` of it
    (`SuiteProtocol.normalised_score`, e.g. return / 10), and the headline `value`; per episode its fields and
    its `value` on the same scale."""
    n = len(results)
    success = 100.0 * sum(r.success for r in results) / n
    success_any = 100.0 * sum(r.success_any for r in results) / n
    mean_return = float(np.mean([r.episode_return for r in results]))
    mean_score = float(score(mean_return))

    def value(r: EpisodeResult) -> float:
        return 100.0 * float(r.success) if metric == "success" else float(score(r.episode_return))

    return {
        "value": success if metric == "success" else mean_score,
        "success": success,
        "success_any": success_any,
        "return": mean_return,
        "score": mean_score,
        "episode_length": float(np.mean([r.length for r in results])),
        "episodes_detail": [{**{f.name: getattr(r, f.name) for f in fields(r) if f.name != "frames"}, "value": value(r)}
                            for r in results],
    }
