"""Expert demonstrations (and the default pre-training video corpus) as LeRobot datasets.

Generic over suites: only the Suite interface is used, so `stp demos --suite dmcontrol
--task walker-walk` works like MetaWorld. One dataset holds one or more tasks:

    observation.images.{camera}     (H, W, 3) uint8 frames (`image` dtype at <= 128 px, else video)
    observation.state               the suite's proprio vector (the low-dim state if it has none)
    observation.environment_state   the full low-dim observation
    action, next.reward, next.success, episode_seed (the reset seed), task (the task name)

Frame t holds the observation before action t; `next.*` are the results of action t.
fps in info.json is the env's control rate (`env.fps`).

Collection is atomic and resumable. Workers roll episodes out in parallel and each finished
episode lands in `<root>.partial/episodes/` as `<task>/<seed>.npz` plus a `.json` marker
(written last, so a killed worker leaves nothing that counts). Re-running the same command
skips the finished episodes. Only when every task has its episodes is the LeRobot dataset
written, into `<root>.partial/dataset`, and renamed to `<root>`; the partial folder is then
removed. So `<root>/meta/info.json` exists only for a complete dataset.

For BC only successful episodes are kept (seeds base_seed, base_seed+1, ... until
`num_episodes` successes per task; the kept seeds are the first successes in seed order,
whatever the worker timing); `keep_failed=True` keeps every episode.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import logging
import multiprocessing
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

import eval  # noqa: F401  (headless rendering, offline hub)
from eval.suites.base import RenderConfig, Suite, get_suite
from stp.io import atomic_write

log = logging.getLogger("stp.demos")
# LeRobot warns at import that torchcodec cannot load without system FFmpeg; we decode with pyav.
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)

IMAGE_DTYPE_MAX_SIZE = 128  # at or below: PNG frames (`image`); above: video
SPEC_FILE = "collection.json"


# --------------------------------------------------------------------------------------------
# One episode
# --------------------------------------------------------------------------------------------
def rollout_expert(env, expert, seed: int, horizon: int, stop_after_success: int | None = None, record: bool = True):
    """Roll the expert out from `env.reset(seed)` for up to `horizon` steps.

    Returns (frames, info): frames is a dict of stacked arrays (None when `record` is False),
    info has success (at the last step, the reference metric), ever_success, first_success,
    length and return. `stop_after_success=k` ends the episode k steps after the first success.
    """
    obs = env.reset(seed)
    expert.reset(seed)
    keys = ("images", "proprio", "state", "action", "reward", "success")
    buffers: dict[str, list] = {key: [] for key in keys}
    total, first_success, steps = 0.0, None, 0
    for t in range(horizon):
        action = np.asarray(expert.act(obs), dtype=np.float32)
        if record:
            buffers["images"].append(obs.images)
            buffers["proprio"].append(obs.proprio)
            buffers["state"].append(obs.state)
            buffers["action"].append(action)
        obs, reward, done, _ = env.step(action)
        steps = t + 1
        total += float(reward)
        if record:
            buffers["reward"].append(np.float32(reward))
            buffers["success"].append(bool(obs.success))
        if obs.success and first_success is None:
            first_success = t
        if done or (stop_after_success is not None and first_success is not None and t >= first_success + stop_after_success):
            break
    info = {
        "success": bool(obs.success),
        "ever_success": first_success is not None,
        "first_success": first_success,
        "length": steps,
        "return": total,
    }
    if not record:
        return None, info
    frames = {f"image.{camera}": np.stack([images[camera] for images in buffers["images"]]) for camera in env.cameras}
    frames["proprio"] = np.stack(buffers["proprio"]).astype(np.float32)
    frames["state"] = np.stack(buffers["state"]).astype(np.float32)
    frames["action"] = np.stack(buffers["action"]).astype(np.float32)
    frames["reward"] = np.asarray(buffers["reward"], dtype=np.float32)
    frames["success"] = np.asarray(buffers["success"], dtype=bool)
    return frames, info


# --------------------------------------------------------------------------------------------
# Workers: each keeps one env + expert per task, closed explicitly when the worker exits
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CollectionSpec:
    """What makes two collections' episodes interchangeable (stored in the partial folder)."""

    suite: str
    cameras: tuple[str, ...]
    image_size: int
    shadows: bool
    reflections: bool
    action_noise: float
    horizon: int
    stop_after_success: int | None


class _Worker:
    def __init__(self, spec: CollectionSpec, episodes_dir: Path, keep_failed: bool):
        self.spec = spec
        self.episodes_dir = episodes_dir
        self.keep_failed = keep_failed
        self.suite: Suite = get_suite(spec.suite)
        self.envs: dict[str, tuple[Any, Any]] = {}

    def _env(self, task: str):
        if task not in self.envs:
            render = RenderConfig(shadows=self.spec.shadows, reflections=self.spec.reflections)
            env = self.suite.make_env(task, cameras=self.spec.cameras, image_size=self.spec.image_size, render=render)
            self.envs[task] = (env, self.suite.make_expert(env, action_noise=self.spec.action_noise))
        return self.envs[task]

    def run(self, task: str, seed: int) -> dict[str, Any]:
        env, expert = self._env(task)
        start = time.perf_counter()
        frames, info = rollout_expert(env, expert, seed, self.spec.horizon, self.spec.stop_after_success)
        info.update(task=task, seed=int(seed), seconds=time.perf_counter() - start, fps=int(getattr(env, "fps", 30)))
        info["kept"] = bool(info["success"] or self.keep_failed)
        folder = self.episodes_dir / _safe(task)
        folder.mkdir(parents=True, exist_ok=True)
        if info["kept"]:
            _atomic_npz(folder / f"{seed}.npz", frames)
        _atomic_text(folder / f"{seed}.json", json.dumps(info))
        return info

    def close(self) -> None:
        for env, _ in self.envs.values():
            env.close()
        self.envs.clear()


_WORKER: _Worker | None = None


def _init_worker(spec: CollectionSpec, episodes_dir: str, keep_failed: bool) -> None:
    global _WORKER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER = _Worker(spec, Path(episodes_dir), keep_failed)
    # Runs at the worker's normal exit (pool.close + join): frees the GL contexts explicitly.
    multiprocessing.util.Finalize(None, _WORKER.close, exitpriority=10)


def _run_in_worker(job: tuple[str, int]) -> dict[str, Any]:
    return _WORKER.run(*job)


# --------------------------------------------------------------------------------------------
# Collection
# --------------------------------------------------------------------------------------------
def _safe(task: str) -> str:
    return task.replace("/", "_")


def _atomic_text(path: Path, text: str) -> None:
    with atomic_write(path) as tmp:
        tmp.write_text(text)


def _atomic_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with atomic_write(path) as tmp, open(tmp, "wb") as file:
        np.savez(file, **arrays)


def _finished(episodes_dir: Path, task: str) -> dict[int, dict[str, Any]]:
    """Episodes of `task` already on disk (json marker present, frames present if kept)."""
    done = {}
    folder = episodes_dir / _safe(task)
    for marker in folder.glob("*.json") if folder.is_dir() else ():
        try:
            info = json.loads(marker.read_text())
        except json.JSONDecodeError:
            continue
        if info.get("kept") and not marker.with_suffix(".npz").is_file():
            continue
        done[int(info["seed"])] = info
    return done


@contextlib.contextmanager
def _lock(path: Path) -> Iterator[None]:
    """An exclusive lock so two processes never build the same dataset at once."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


class _Scheduler:
    """Hands out (task, seed) jobs in seed order per task until each task has enough kept episodes.

    A task gets its next seed while kept + pending < wanted (pending ones may still fail), so the
    set of finished seeds is always a prefix and the kept episodes are the first ones in seed order.
    """

    def __init__(self, tasks, num_episodes, base_seed, max_attempts, keep_failed, finished):
        self.num_episodes = num_episodes
        self.keep_failed = keep_failed
        self.results = {task: dict(finished[task]) for task in tasks}
        self.pending: dict[str, int] = {task: 0 for task in tasks}
        self.next_seed = {task: base_seed for task in tasks}
        self.last_seed = {task: base_seed + max_attempts - 1 for task in tasks}
        self.tasks = list(tasks)

    def kept(self, task: str) -> int:
        return self.selected_count(task)

    def selected_count(self, task: str) -> int:
        return len(self.selected(task))

    def selected(self, task: str) -> list[int]:
        seeds = sorted(s for s, info in self.results[task].items() if info["kept"] and (self.keep_failed or info["success"]))
        return seeds[: self.num_episodes]

    def next_job(self) -> tuple[str, int] | None:
        for task in self.tasks:
            while self.next_seed[task] <= self.last_seed[task]:
                if len(self.selected(task)) + self.pending[task] >= self.num_episodes:
                    break
                seed = self.next_seed[task]
                self.next_seed[task] += 1
                if seed in self.results[task]:  # finished in an earlier (interrupted) run
                    continue
                self.pending[task] += 1
                return task, seed
        return None

    def done(self, info: dict[str, Any]) -> None:
        self.pending[info["task"]] -= 1
        self.results[info["task"]][info["seed"]] = info


def collect_demos(
    suite_name: str,
    tasks: str | Sequence[str],
    root: str | Path,
    num_episodes: int | None = None,
    base_seed: int = 0,
    cameras: Sequence[str] | None = None,
    image_size: int | None = None,
    render: RenderConfig | None = None,
    action_noise: float = 0.0,
    horizon: int | None = None,
    stop_after_success: int | None = None,
    workers: int = 1,
    keep_failed: bool = False,
    max_attempts: int | None = None,
    profile: str = "cpu",
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Roll out the suite's expert and write one LeRobot dataset at `root`; returns a summary.

    Unset arguments come from the suite's protocol (`configs/suites/{suite}/{profile}.yaml`):
    num_demos, cameras, image_size, render settings, horizon. Episode seeds are base_seed,
    base_seed + 1, ... per task (at most `max_attempts`, default 3 * num_episodes + 10).
    """
    from tqdm import tqdm

    suite = get_suite(suite_name)
    protocol = suite.protocol(profile)
    tasks = [tasks] if isinstance(tasks, str) else list(tasks)
    if not tasks:
        raise ValueError("no tasks given")
    unknown = [t for t in tasks if t not in suite.available_tasks()]
    if unknown:
        raise KeyError(f"unknown {suite_name} task(s) {unknown}; expected some of {sorted(suite.available_tasks())}")
    num_episodes = protocol.num_demos if num_episodes is None else int(num_episodes)
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    render = protocol.render if render is None else render
    spec = CollectionSpec(
        suite=suite_name,
        cameras=tuple(protocol.cameras if cameras is None else cameras),
        image_size=int(protocol.image_size if image_size is None else image_size),
        shadows=bool(render.shadows),
        reflections=bool(render.reflections),
        action_noise=float(action_noise),
        horizon=int(protocol.horizon if horizon is None else horizon),
        stop_after_success=stop_after_success,
    )
    if not spec.cameras:
        raise ValueError("a demo dataset needs at least one camera")
    max_attempts = 3 * num_episodes + 10 if max_attempts is None else int(max_attempts)

    root = Path(root).expanduser().resolve()
    partial = root.with_name(root.name + ".partial")
    with _lock(root.with_name(root.name + ".lock")):
        if (root / "meta" / "info.json").is_file() and not overwrite:
            raise FileExistsError(f"{root} already holds a dataset (pass overwrite=True / --overwrite to rebuild it)")
        if root.is_dir() and not any(root.iterdir()):
            root.rmdir()  # an empty folder is no dataset; the finished one is renamed into its place
        elif root.exists() and not overwrite:
            raise FileExistsError(f"{root} exists and is not a dataset; choose another root or pass --overwrite")
        episodes_dir = partial / "episodes"
        spec_path = partial / SPEC_FILE
        spec_json = json.dumps(dataclasses.asdict(spec), sort_keys=True)
        if spec_path.is_file() and spec_path.read_text() != spec_json:
            log.warning("%s was collected with other settings; discarding its episodes", partial)
            shutil.rmtree(partial)
        episodes_dir.mkdir(parents=True, exist_ok=True)
        _atomic_text(spec_path, spec_json)
        handler = logging.FileHandler(partial / "collect.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(handler)
        try:
            finished = {task: _finished(episodes_dir, task) for task in tasks}
            resumed = sum(len(v) for v in finished.values())
            if resumed:
                log.info("resuming: %d finished episodes in %s", resumed, episodes_dir)
            scheduler = _Scheduler(tasks, num_episodes, base_seed, max_attempts, keep_failed, finished)
            start = time.perf_counter()
            bar = tqdm(total=num_episodes * len(tasks), desc=f"demos {suite_name}", disable=not progress, unit="ep")
            bar.update(sum(scheduler.selected_count(t) for t in tasks))
            _run_jobs(scheduler, spec, episodes_dir, keep_failed, workers, bar)
            bar.close()
            collect_seconds = time.perf_counter() - start
            target = partial / "dataset"
            summary = _write_dataset(suite_name, tasks, scheduler, episodes_dir, partial, target, root.name, spec)
            summary.update(root=str(root), collect_seconds=collect_seconds, workers=workers, resumed_episodes=resumed)
            log.info("wrote %s: %s", root, json.dumps(summary["tasks"]))
            _atomic_text(target / "meta" / "stp_demos.json", json.dumps(summary, indent=2))
            shutil.copy(partial / "collect.log", target / "meta" / "collect.log")
            _move_into_place(target, root, overwrite)
        finally:
            log.removeHandler(handler)
            handler.close()
        shutil.rmtree(partial, ignore_errors=True)
    return summary


def _run_jobs(scheduler: _Scheduler, spec, episodes_dir: Path, keep_failed: bool, workers: int, bar) -> None:
    def report(info: dict[str, Any]) -> None:
        before = scheduler.selected_count(info["task"])
        scheduler.done(info)
        bar.update(scheduler.selected_count(info["task"]) - before)
        log.info(
            "%s seed %d: success=%s first_success=%s length=%d %.1fs",
            info["task"], info["seed"], info["success"], info["first_success"], info["length"], info["seconds"],
        )

    if workers <= 1:
        worker = _Worker(spec, episodes_dir, keep_failed)
        try:
            while (job := scheduler.next_job()) is not None:
                report(worker.run(*job))
        finally:
            worker.close()
        return
    context = multiprocessing.get_context("spawn")  # a fresh GL context per worker
    with context.Pool(workers, initializer=_init_worker, initargs=(spec, str(episodes_dir), keep_failed)) as pool:
        in_flight = []
        try:
            while True:
                while len(in_flight) < 2 * workers and (job := scheduler.next_job()) is not None:
                    in_flight.append(pool.apply_async(_run_in_worker, (job,)))
                if not in_flight:
                    break
                ready = next((r for r in in_flight if r.ready()), None)
                if ready is None:
                    in_flight[0].wait(0.05)
                    continue
                in_flight.remove(ready)
                report(ready.get())
        finally:
            pool.close()
            pool.join()


def _features(spec: CollectionSpec, sample: dict[str, np.ndarray]) -> dict[str, dict]:
    image_dtype = "image" if spec.image_size <= IMAGE_DTYPE_MAX_SIZE else "video"
    features = {
        f"observation.images.{camera}": {
            "dtype": image_dtype,
            "shape": tuple(sample[f"image.{camera}"].shape[1:]),
            "names": ["height", "width", "channels"],
        }
        for camera in spec.cameras
    }
    state_key = "proprio" if sample["proprio"].shape[1] > 0 else "state"
    features["observation.state"] = {"dtype": "float32", "shape": (sample[state_key].shape[1],), "names": None}
    features["observation.environment_state"] = {"dtype": "float32", "shape": (sample["state"].shape[1],), "names": None}
    features["action"] = {"dtype": "float32", "shape": (sample["action"].shape[1],), "names": None}
    features["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    features["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    features["episode_seed"] = {"dtype": "int64", "shape": (1,), "names": None}
    return features


def _move_into_place(target: Path, root: Path, overwrite: bool) -> None:
    """Rename the finished dataset to `root` (replacing an old one only with `overwrite`)."""
    if not root.exists():
        os.replace(target, root)
        return
    if not overwrite:
        raise FileExistsError(f"{root} appeared while collecting; not replacing it")
    old = root.with_name(root.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    os.replace(root, old)
    os.replace(target, root)
    shutil.rmtree(old, ignore_errors=True)


def _write_dataset(suite_name, tasks, scheduler: _Scheduler, episodes_dir: Path, partial: Path, target: Path, name: str, spec):
    """Write the kept episodes (task order, then seed order) as one LeRobot dataset at `target`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    selected = [(task, seed) for task in tasks for seed in scheduler.selected(task)]
    if not selected:
        raise RuntimeError(f"the {suite_name} expert kept no episode of {tasks} (see {partial / 'collect.log'})")
    per_task = {}
    for task in tasks:
        results = scheduler.results[task].values()
        per_task[task] = {
            "attempted": len(results),
            "expert_success_rate": float(np.mean([r["success"] for r in results])) if results else 0.0,
            "kept": len(scheduler.selected(task)),
            "seeds": scheduler.selected(task),
        }
        if per_task[task]["kept"] < scheduler.num_episodes:
            log.warning("%s: only %d of %d episodes kept after %d attempts", task, per_task[task]["kept"], scheduler.num_episodes, len(results))
        log.info("%s: expert success %.2f over %d episodes", task, per_task[task]["expert_success_rate"], len(results))

    with np.load(episodes_dir / _safe(selected[0][0]) / f"{selected[0][1]}.npz") as archive:
        first = {key: archive[key] for key in archive.files}
    fps = int(scheduler.results[selected[0][0]][selected[0][1]]["fps"])
    features = _features(spec, first)
    state_key = "proprio" if first["proprio"].shape[1] > 0 else "state"
    shutil.rmtree(target, ignore_errors=True)  # a write killed half-way starts over
    dataset = LeRobotDataset.create(
        repo_id=f"local/{name}", fps=fps, features=features, root=target,
        use_videos=any(f["dtype"] == "video" for f in features.values()), image_writer_threads=2,
    )
    frames_total = 0
    try:
        for task, seed in selected:
            with np.load(episodes_dir / _safe(task) / f"{seed}.npz") as archive:
                data = {key: archive[key] for key in archive.files}  # NpzFile re-reads on every access
            for t in range(data["action"].shape[0]):
                frame = {f"observation.images.{camera}": data[f"image.{camera}"][t] for camera in spec.cameras}
                frame.update({
                    "observation.state": data[state_key][t],
                    "observation.environment_state": data["state"][t],
                    "action": data["action"][t],
                    "next.reward": data["reward"][t : t + 1],
                    "next.success": data["success"][t : t + 1],
                    "episode_seed": np.array([seed], dtype=np.int64),
                    "task": task,
                })
                dataset.add_frame(frame)
            frames_total += int(data["action"].shape[0])
            dataset.save_episode()
    finally:
        dataset.finalize()
    images = target / "images"  # LeRobot's scratch folder for PNGs, empty once embedded
    if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
        shutil.rmtree(images)
    return {
        "suite": suite_name,
        "episodes": len(selected),
        "frames": frames_total,
        "fps": fps,
        "spec": dataclasses.asdict(spec),
        "tasks": per_task,
    }


def open_dataset(root: str | Path):
    """The LeRobot dataset at `root`, read offline; a clear error when `root` is not a finished dataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root).expanduser()
    if not (root / "meta" / "info.json").is_file():
        hint = ""
        if root.with_name(root.name + ".partial").exists():
            hint = f" (an unfinished collection is in {root.name}.partial: re-run the same command to resume it)"
        raise FileNotFoundError(f"{root}: not a LeRobot dataset, {root / 'meta' / 'info.json'} is missing{hint}")
    return LeRobotDataset(repo_id=f"local/{root.name}", root=root, video_backend="pyav")


# --------------------------------------------------------------------------------------------
# The default pre-training corpus: noisy MetaWorld experts on tasks other than the evaluation ones
# --------------------------------------------------------------------------------------------
CORPUS_NAME = "metaworld-v1"
# Twelve tasks with varied objects and motions. None shares its object with an evaluation
# task (assembly/disassemble, bin-picking, button-press-topdown(-wall), drawer-open/close, hammer).
CORPUS_TASKS: tuple[str, ...] = (
    "basketball", "box-close", "coffee-push", "dial-turn", "door-open", "faucet-open",
    "lever-pull", "pick-place", "plate-slide", "push", "sweep-into", "window-open",
)
CORPUS_EPISODES = 4  # per task
CORPUS_HORIZON = 150  # steps at most; noisy experts solve these tasks in ~40-140 steps
CORPUS_STOP_AFTER_SUCCESS = 10  # a video of a finished task is a still image: stop soon after
CORPUS_NOISE = 0.3  # Gaussian action noise (actions in [-1, 1]): varied motion, most still succeed
CORPUS_IMAGE_SIZE = 112
CORPUS_SEED = 10_000  # seeds disjoint from the evaluation seeds (100-400)


def held_out_tasks(evaluation_tasks: Sequence[str]) -> set[str]:
    """Evaluation tasks and the variants that share their objects (kept out of the corpus)."""
    from eval.suites.metaworld import all_tasks

    related = {"assembly": ["disassemble"], "drawer-open": ["drawer-close"]}
    held = set(evaluation_tasks)
    for task in evaluation_tasks:
        held.update(t for t in all_tasks() if t.startswith(task))
        held.update(related.get(task, []))
    return held


def corpus_tasks() -> tuple[str, ...]:
    """The corpus' tasks; asserts that no evaluation task (or close variant) is among them."""
    from eval.suites.metaworld import EVALUATION_TASKS

    overlap = set(CORPUS_TASKS) & held_out_tasks(EVALUATION_TASKS)
    if overlap:
        raise ValueError(f"corpus tasks {sorted(overlap)} overlap the evaluation tasks")
    return CORPUS_TASKS


def default_corpus_root() -> Path:
    """$STP_CACHE/corpus/metaworld-v1, or ~/.cache/stp/corpus/metaworld-v1."""
    cache = Path(os.environ.get("STP_CACHE", Path.home() / ".cache" / "stp")).expanduser()
    return cache / "corpus" / CORPUS_NAME


def build_corpus(
    root: str | Path | None = None,
    tasks: Sequence[str] | None = None,
    episodes: int = CORPUS_EPISODES,
    horizon: int = CORPUS_HORIZON,
    image_size: int = CORPUS_IMAGE_SIZE,
    workers: int = 2,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Render the corpus (every episode kept, success or not) into one LeRobot dataset."""
    from eval.suites.metaworld import EVALUATION_TASKS

    tasks = corpus_tasks() if tasks is None else tuple(tasks)
    overlap = set(tasks) & held_out_tasks(EVALUATION_TASKS)
    if overlap:
        raise ValueError(f"the corpus must not contain evaluation tasks; got {sorted(overlap)}")
    return collect_demos(
        "metaworld", tasks, default_corpus_root() if root is None else root, num_episodes=episodes,
        base_seed=CORPUS_SEED, cameras=("top_cap2",), image_size=image_size, render=RenderConfig(),
        action_noise=CORPUS_NOISE, horizon=horizon, stop_after_success=CORPUS_STOP_AFTER_SUCCESS,
        workers=workers, keep_failed=True, overwrite=overwrite, progress=progress,
    )


def ensure_corpus(root: str | Path | None = None, workers: int = 2) -> Path:
    """The default corpus' root, rendered on first use (a few minutes on 2 cores) and cached."""
    root = (default_corpus_root() if root is None else Path(root)).expanduser().resolve()
    summary = root / "meta" / "stp_demos.json"
    if summary.is_file():
        spec = json.loads(summary.read_text()).get("spec", {})
        if spec.get("action_noise") != CORPUS_NOISE or spec.get("horizon") != CORPUS_HORIZON:
            log.warning("%s was rendered with other corpus settings (%s); `stp demos --corpus --overwrite` rebuilds it",
                        root, spec)
    if not (root / "meta" / "info.json").is_file():
        log.info("rendering the default video corpus into %s (first use)", root)
        try:
            build_corpus(root, workers=workers)
        except FileExistsError:  # another process finished it while we waited for the lock
            pass
    return root


# --------------------------------------------------------------------------------------------
# stp demos
# --------------------------------------------------------------------------------------------
def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="metaworld", help="suite name (metaworld, dmcontrol, kitchen)")
    parser.add_argument("--task", action="append", default=None, help="task name (repeatable); default: the suite's evaluation tasks")
    parser.add_argument("--root", type=Path, default=None, help="dataset folder; with several tasks one dataset per task under it, unless --one-dataset (default ./demos/{suite})")
    parser.add_argument("--profile", default="cpu", help="protocol giving the defaults below (configs/suites/{suite}/{profile}.yaml)")
    parser.add_argument("--episodes", type=int, default=None, help="kept episodes per task (default: the protocol's num_demos)")
    parser.add_argument("--base-seed", type=int, default=0, help="episode seeds are base_seed, base_seed+1, ...")
    parser.add_argument("--camera", action="append", default=None, help="camera (repeatable; default: the protocol's)")
    parser.add_argument("--image-size", type=int, default=None)
    parser.add_argument("--horizon", type=int, default=None)
    parser.add_argument("--shadows", action="store_true", help="render shadows (use the same setting for evaluation)")
    parser.add_argument("--reflections", action="store_true", help="render reflections (same caveat)")
    parser.add_argument("--action-noise", type=float, default=0.0, help="std of Gaussian noise added to expert actions")
    parser.add_argument("--stop-after-success", type=int, default=None, help="end an episode this many steps after first success")
    parser.add_argument("--keep-failed", action="store_true", help="keep unsuccessful episodes too")
    parser.add_argument("--one-dataset", action="store_true", help="all tasks in one dataset at --root")
    parser.add_argument("--workers", type=int, default=1, help="worker processes rendering in parallel")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument("--corpus", action="store_true", help="build the default pre-training video corpus instead")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.corpus:
        root = default_corpus_root() if args.root is None else args.root
        if (root / "meta" / "info.json").is_file() and not args.overwrite:
            print(f"{root}: the corpus is already built (--overwrite rebuilds it)")
            return 0
        summary = build_corpus(args.root, workers=max(1, args.workers), overwrite=args.overwrite)
        print(json.dumps({"root": summary["root"], "episodes": summary["episodes"], "frames": summary["frames"],
                          "seconds": round(summary["collect_seconds"], 1)}))
        return 0
    suite = get_suite(args.suite)
    tasks = args.task or list(suite.evaluation_tasks)
    base = args.root or Path("demos") / args.suite
    groups = [(tasks, base)] if args.one_dataset or args.root and len(tasks) == 1 else [([t], base / t) for t in tasks]
    render = None
    if args.shadows or args.reflections:
        render = RenderConfig(shadows=args.shadows, reflections=args.reflections)
    for group, root in groups:
        summary = collect_demos(
            args.suite, group, root, num_episodes=args.episodes, base_seed=args.base_seed,
            cameras=args.camera, image_size=args.image_size, render=render, action_noise=args.action_noise,
            horizon=args.horizon, stop_after_success=args.stop_after_success, workers=max(1, args.workers),
            keep_failed=args.keep_failed, profile=args.profile, overwrite=args.overwrite,
        )
        rates = ", ".join(f"{t}: {v['expert_success_rate']:.2f} ({v['kept']} kept)" for t, v in summary["tasks"].items())
        print(f"{summary['root']}: {summary['episodes']} episodes, {summary['frames']} frames; expert success {rates}")
    return 0
