"""Expert demonstrations as LeRobot datasets: the worker pool, the seed scheduler and the dataset writer.

Generic over suites: only the Suite interface is used, so `stp demos --suite dmcontrol
--task walker-walk` works like MetaWorld. One dataset holds one or more tasks:

    observation.images.{camera}     (H, W, 3) uint8 frames: PNG (`image` dtype, lossless, the frames the
                                    rollouts see) at every size; lossy AV1 video only with `video=True`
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

Seeds start at the protocol's `demo_base_seed` (100000: far from every evaluation seed) unless
`base_seed` is given. For BC only successful episodes are kept (seeds base_seed, base_seed+1, ... until
`num_episodes` successes per task; the kept seeds are the first successes in seed order,
whatever the worker timing); `keep_failed=True` keeps every episode.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from eval.episode import rollout_expert
from eval.suites.base import RenderConfig, Suite, get_suite, max_demo_attempts
from stp.data.lerobot import is_dataset, write_dataset
from stp.errors import ConfigError, DataError
from stp.io import atomic_write, file_lock, write_text_atomic

SUMMARY_FILE = "meta/stp_demos.json"  # a demo dataset's collection summary (demo_summary)
log = logging.getLogger("stp.demos")


class DatasetExists(DataError, FileExistsError):
    """The target root already holds something (a user's mistake unless `overwrite`)."""


SPEC_FILE = "collection.json"


# --------------------------------------------------------------------------------------------
# Workers: each keeps one env + expert per task, closed explicitly when the worker exits
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CollectionSpec:
    """What makes two collections' episodes interchangeable (stored in the partial folder)."""

    suite: str
    cameras: tuple[str, ...]
    image_size: int
    render: RenderConfig  # resolved for the suite (no None fields)
    render_version: str  # RenderConfig.version(suite): `stp bc` refuses demos rendered otherwise than its rollouts
    action_noise: float
    horizon: int
    stop_after_success: int | None
    expert_options: tuple[tuple[str, Any], ...] = ()  # extra keyword arguments of Suite.make_expert (e.g. DMControl's replay_from)
    # (task, return): an episode succeeds when its return reaches it (the protocol's demo_min_fraction x the
    # expert's return over the horizon), instead of the suite's success signal
    min_returns: tuple[tuple[str, float], ...] = ()
    noise_free_labels: bool = False  # the recorded action is the expert's before action_noise (DART)

    def as_dict(self) -> dict[str, Any]:
        """The stored form; without min_returns / noise_free_labels at their defaults (datasets written before
        them still match)."""
        data = dataclasses.asdict(self)
        for key in ("min_returns", "noise_free_labels"):
            if not data[key]:
                data.pop(key)
        return data


class _Worker:
    """One env + expert per task; `run` rolls an episode out and, with an `episodes_dir`, stores it
    (without one, e.g. `stp experts`, only the episode's info is returned)."""

    def __init__(self, spec: CollectionSpec, episodes_dir: Path | None, keep_failed: bool):
        self.spec = spec
        self.episodes_dir = episodes_dir
        self.keep_failed = keep_failed
        self.suite: Suite = get_suite(spec.suite)
        self.envs: dict[str, tuple[Any, Any]] = {}

    def _env(self, task: str):
        if task not in self.envs:
            env = self.suite.make_env(task, cameras=self.spec.cameras, image_size=self.spec.image_size, render=self.spec.render)
            self.envs[task] = (env, self.suite.make_expert(env, action_noise=self.spec.action_noise,
                                                                **dict(self.spec.expert_options)))
        return self.envs[task]

    def run(self, task: str, seed: int) -> dict[str, Any]:
        env, expert = self._env(task)
        start = time.perf_counter()
        frames, info = rollout_expert(env, expert, seed, self.spec.horizon, self.spec.stop_after_success,
                                      record=self.episodes_dir is not None, noise_free_labels=self.spec.noise_free_labels)
        info.update(task=task, seed=int(seed), seconds=time.perf_counter() - start, fps=int(getattr(env, "fps", 30)))
        min_return = dict(self.spec.min_returns).get(task)
        if min_return is not None:  # demo filtering by return (SuiteProtocol.demo_min_fraction)
            info.update(success=bool(info["return"] >= min_return), min_return=float(min_return))
        info["kept"] = bool(info["success"] or self.keep_failed)
        if self.episodes_dir is None:
            return info
        folder = self.episodes_dir / _safe(task)
        folder.mkdir(parents=True, exist_ok=True)
        if info["kept"]:
            _atomic_npz(folder / f"{seed}.npz", frames)
        write_text_atomic(folder / f"{seed}.json", json.dumps(info))
        return info

    def close(self) -> None:
        for env, _ in self.envs.values():
            env.close()
        self.envs.clear()


_WORKER: _Worker | None = None


def _init_worker(spec: CollectionSpec, episodes_dir: str | None, keep_failed: bool) -> None:
    global _WORKER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER = _Worker(spec, None if episodes_dir is None else Path(episodes_dir), keep_failed)
    # Runs at the worker's normal exit (pool.close + join): frees the GL contexts explicitly.
    multiprocessing.util.Finalize(None, _WORKER.close, exitpriority=10)


def _run_in_worker(job: tuple[str, int]) -> dict[str, Any]:
    return _WORKER.run(*job)


# --------------------------------------------------------------------------------------------
# Collection
# --------------------------------------------------------------------------------------------
def _safe(task: str) -> str:
    return task.replace("/", "_")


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


@dataclass(frozen=True)
class DemoOptions:
    """How `collect_demos` collects; None fields come from the suite's protocol (`configs/suites/{suite}/{profile}.yaml`
    or `protocol`): num_demos, cameras, image_size, render settings, horizon, demo_base_seed. Validated when made."""

    num_episodes: int | None = None  # kept episodes per task
    base_seed: int | None = None  # episode seeds base_seed, base_seed + 1, ... per task
    cameras: Sequence[str] | None = None
    image_size: int | None = None
    render: RenderConfig | None = None
    action_noise: float | None = None  # std of Gaussian noise added to the expert's actions
    noise_free_labels: bool | None = None  # record the expert's action before the noise as the label (DART); the noisy one runs
    horizon: int | None = None
    stop_after_success: int | None = None  # end an episode this many steps after its first success
    workers: int = 1
    keep_failed: bool = False
    max_attempts: int | None = None  # episode seeds tried per task (default eval.suites.base.max_demo_attempts)
    profile: str = "cpu"
    overwrite: bool = False
    progress: bool = True
    video: bool = False  # lossy AV1 video instead of lossless PNG frames (docs/evaluation.md)
    expert_options: dict[str, Any] | None = None  # extra keyword arguments of Suite.make_expert
    protocol: Any = None  # a SuiteProtocol replacing the profile's

    def __post_init__(self) -> None:
        if self.num_episodes is not None and int(self.num_episodes) < 1:
            raise ConfigError(f"num_episodes must be >= 1, got {self.num_episodes}")
        if self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers}")
        if self.action_noise is not None and self.action_noise < 0:
            raise ConfigError(f"action_noise must be >= 0, got {self.action_noise}")
        if self.max_attempts is not None and int(self.max_attempts) < 1:
            raise ConfigError(f"max_attempts must be >= 1, got {self.max_attempts}")


@dataclass(frozen=True)
class CollectionPlan:
    """A collection with every default resolved: what is rolled out and how many."""

    suite: str
    tasks: list[str]
    spec: CollectionSpec
    num_episodes: int
    base_seed: int
    max_attempts: int


def plan_collection(suite_name: str, tasks: str | Sequence[str], options: DemoOptions) -> CollectionPlan:
    """The options resolved against the suite's protocol; ConfigError for unknown tasks or a missing camera."""
    suite = get_suite(suite_name)
    protocol = suite.protocol(options.profile) if options.protocol is None else options.protocol
    tasks = [tasks] if isinstance(tasks, str) else list(tasks)
    if not tasks:
        raise ConfigError("no tasks given")
    suite.check_tasks(tasks)
    num_episodes = protocol.num_demos if options.num_episodes is None else int(options.num_episodes)
    render = protocol.render if options.render is None else options.render
    horizon = int(protocol.horizon if options.horizon is None else options.horizon)
    expert_options = dict(options.expert_options or {})
    if protocol.demo_expert and "replay_from" not in expert_options:
        expert_options.setdefault("expert", protocol.demo_expert)
    min_returns = ()
    if protocol.demo_min_fraction > 0 and not options.keep_failed:
        if horizon == protocol.horizon:
            min_returns = tuple((task, protocol.demo_min_fraction * protocol.expert_return(task)) for task in tasks)
        else:  # the expert's return is known over the protocol's horizon only
            log.warning("demos of %d steps, not the protocol's %d: kept by the suite's success signal, not by "
                        "demo_min_fraction x the expert's return over %d steps", horizon, protocol.horizon, protocol.horizon)
    spec = CollectionSpec(
        suite=suite_name, cameras=tuple(protocol.cameras if options.cameras is None else options.cameras),
        image_size=int(protocol.image_size if options.image_size is None else options.image_size),
        render=render.resolve(suite_name), render_version=render.version(suite_name),
        action_noise=float(protocol.demo_action_noise if options.action_noise is None else options.action_noise), horizon=horizon, stop_after_success=options.stop_after_success,
        expert_options=tuple(sorted(expert_options.items())), min_returns=min_returns,
        noise_free_labels=bool(protocol.demo_noise_free_labels if options.noise_free_labels is None else options.noise_free_labels),
    )
    if not spec.cameras:
        raise ConfigError("a demo dataset needs at least one camera")
    for key in ("image_size", "horizon"):
        if getattr(spec, key) < 1:
            raise ConfigError(f"{key} must be >= 1, got {getattr(spec, key)}")
    base_seed = protocol.demo_base_seed if options.base_seed is None else int(options.base_seed)
    max_attempts = max_demo_attempts(num_episodes) if options.max_attempts is None else int(options.max_attempts)
    return CollectionPlan(suite_name, tasks, spec, num_episodes, base_seed, max_attempts)


def collect_demos(suite_name: str, tasks: str | Sequence[str], root: str | Path, options: DemoOptions | None = None,
                  **fields: Any) -> dict[str, Any]:
    """Roll out the suite's expert and write one LeRobot dataset at `root`; returns a summary.

    `options` (a DemoOptions), with any of its `fields` given as keywords replacing its own. Frames are stored
    losslessly (PNG); `video=True` stores lossy AV1 video (smaller, but the embeddings of decoded frames differ
    from those of the rendered ones). With the protocol's `demo_min_fraction`, an episode is kept when its
    return reaches that fraction of the expert's return over the horizon (`expert_returns`). A rerun of the
    same collection returns the stored summary; an interrupted one resumes from its finished episodes.
    """
    options = dataclasses.replace(options or DemoOptions(), **fields)
    plan = plan_collection(suite_name, tasks, options)
    root = Path(root).expanduser().resolve()
    with file_lock(root.with_name(root.name + ".lock"), "a demo collection into the same root"):
        if is_dataset(root) and not options.overwrite:
            finished = _same_collection(root, plan.spec, plan.tasks, plan.num_episodes, plan.base_seed, plan.max_attempts,
                                        options.video)
            if finished is not None:  # a rerun of the same command (e.g. a resumed pipeline): nothing to do
                log.info("%s: already collected with these settings", root)
                return finished
            raise DatasetExists(f"{root} already holds a dataset collected with other settings (or by another tool); "
                                "pass overwrite=True / --overwrite to rebuild it")
        if root.is_dir() and not any(root.iterdir()):
            root.rmdir()  # an empty folder is no dataset; the finished one is renamed into its place
        elif root.exists() and not is_dataset(root):  # --overwrite replaces a dataset, never other files
            kind = "a folder of other files" if root.is_dir() else "a file"
            raise DatasetExists(f"{root} is {kind}, not a demo dataset; choose another root (--overwrite replaces only a dataset)")
        return _collect_into(root, plan, options)


def _collect_into(root: Path, plan: CollectionPlan, options: DemoOptions) -> dict[str, Any]:
    """Roll out into `{root}.partial` (resuming its finished episodes), write the dataset, move it into place."""
    from stp.progress import bar as progress_bar

    partial = root.with_name(root.name + ".partial")
    episodes_dir, spec_path = partial / "episodes", partial / SPEC_FILE
    spec_json = json.dumps(plan.spec.as_dict(), sort_keys=True)
    if spec_path.is_file() and spec_path.read_text() != spec_json:
        log.warning("%s was collected with other settings; discarding its episodes", partial)
        shutil.rmtree(partial)
    episodes_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(spec_path, spec_json)
    handler = logging.FileHandler(partial / "collect.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    try:
        finished = {task: _finished(episodes_dir, task) for task in plan.tasks}
        resumed = sum(len(v) for v in finished.values())
        if resumed:
            log.info("resuming: %d finished episodes in %s", resumed, episodes_dir)
        scheduler = _Scheduler(plan.tasks, plan.num_episodes, plan.base_seed, plan.max_attempts, options.keep_failed, finished)
        start = time.perf_counter()
        bar = progress_bar(total=plan.num_episodes * len(plan.tasks), desc=f"demos {plan.suite}", progress=options.progress,
                           unit="ep")
        bar.update(sum(scheduler.selected_count(t) for t in plan.tasks))

        def report(info: dict[str, Any]) -> None:
            before = scheduler.selected_count(info["task"])
            scheduler.done(info)
            bar.update(scheduler.selected_count(info["task"]) - before)
            log.info("%s seed %d: success=%s first_success=%s length=%d %.1fs", info["task"], info["seed"],
                     info["success"], info["first_success"], info["length"], info["seconds"])

        try:
            run_episodes(plan.spec, scheduler.next_job, report, options.workers, episodes_dir, options.keep_failed)
        finally:
            bar.close()
        collect_seconds = time.perf_counter() - start
        target = partial / "dataset"
        summary = _write_dataset(plan.suite, plan.tasks, scheduler, episodes_dir, partial, target, root.name, plan.spec,
                                 options.video)
        summary.update(root=str(root), collect_seconds=collect_seconds, workers=options.workers, resumed_episodes=resumed)
        log.info("wrote %s: %s", root, json.dumps(summary["tasks"]))
        write_text_atomic(target / SUMMARY_FILE, json.dumps(summary, indent=2))
        shutil.copy(partial / "collect.log", target / "meta" / "collect.log")
        _move_into_place(target, root, options.overwrite)
    finally:
        log.removeHandler(handler)
        handler.close()
    shutil.rmtree(partial, ignore_errors=True)
    return summary


def run_episodes(
    spec: CollectionSpec,
    next_job: Callable[[], tuple[str, int] | None],
    report: Callable[[dict[str, Any]], None],
    workers: int = 1,
    episodes_dir: Path | None = None,
    keep_failed: bool = False,
) -> None:
    """The one pool of expert episodes: (task, seed) jobs from `next_job()` (None: no more for now) run in
    `workers` spawned processes (1: this process), each finished episode's info goes to `report` in this
    process. With `episodes_dir` the episodes are stored there (demos); without, only measured (experts)."""
    if workers <= 1:
        worker = _Worker(spec, episodes_dir, keep_failed)
        try:
            while (job := next_job()) is not None:
                report(worker.run(*job))
        finally:
            worker.close()
        return
    context = multiprocessing.get_context("spawn")  # a fresh GL context per worker
    folder = None if episodes_dir is None else str(episodes_dir)
    with context.Pool(workers, initializer=_init_worker, initargs=(spec, folder, keep_failed)) as pool:
        in_flight = []
        try:
            while True:
                while len(in_flight) < 2 * workers and (job := next_job()) is not None:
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


def demo_summary(root: str | Path) -> dict[str, Any] | None:
    """The collection summary `stp demos` keeps in a dataset (SUMMARY_FILE: settings, per-task attempts, expert
    success rate, kept seeds), or None for a dataset another tool wrote; DataError for an unreadable one."""
    path = Path(root) / SUMMARY_FILE
    if not path.is_file():
        return None
    try:
        summary = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DataError(f"{path}: unreadable collection summary ({error})") from None
    if not isinstance(summary, dict):
        raise DataError(f"{path}: the collection summary is not a JSON object")
    return summary


def expert_success_rate(root: Path, task: str) -> float | None:
    """The expert's success rate in the collection of `task`'s demos at `root` (SUMMARY_FILE), or None
    when the dataset was not written by `stp demos`."""
    rate = (demo_summary(root) or {}).get("tasks", {}).get(task, {}).get("expert_success_rate")
    return None if rate is None else float(rate)


def _same_collection(root: Path, spec: CollectionSpec, tasks: Sequence[str], num_episodes: int, base_seed: int,
                     max_attempts: int, video: bool) -> dict[str, Any] | None:
    """The stored summary (meta/stp_demos.json) when the dataset at `root` is what these arguments would
    collect (same spec, tasks, episode counts, seeds within the range, storage), else None."""
    summary = demo_summary(root)
    if summary is None:
        return None
    same = (summary.get("spec") == json.loads(json.dumps(spec.as_dict()))
            and list(summary.get("tasks", {})) == list(tasks)
            and summary.get("storage", "png") == ("video" if video else "png")
            and all(info["kept"] == num_episodes and all(base_seed <= s < base_seed + max_attempts for s in info["seeds"])
                    for info in summary["tasks"].values()))
    return summary if same else None


def _features(spec: CollectionSpec, sample: dict[str, np.ndarray], video: bool = False) -> dict[str, dict]:
    image_dtype = "video" if video else "image"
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
    if not overwrite or not is_dataset(root):
        raise DatasetExists(f"{root} appeared while collecting; not replacing it")
    old = Path(tempfile.mkdtemp(prefix=f".{root.name}.old.", dir=root.parent))  # ours alone: never a user's <root>.old
    os.replace(root, old)
    os.replace(target, root)
    shutil.rmtree(old, ignore_errors=True)


def _write_dataset(suite_name, tasks, scheduler: _Scheduler, episodes_dir: Path, partial: Path, target: Path, name: str, spec,
                   video: bool = False):
    """Write the kept episodes (task order, then seed order) as one LeRobot dataset at `target`."""
    selected = [(task, seed) for task in tasks for seed in scheduler.selected(task)]
    if not selected:
        raise DataError(f"the {suite_name} expert kept no episode of {tasks} in the attempts allowed (see "
                        f"{partial / 'collect.log'}); keep_failed=true keeps unsuccessful ones, or raise max_attempts / horizon")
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
    state_key = "proprio" if first["proprio"].shape[1] > 0 else "state"

    def episode_frames(task: str, seed: int):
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
            yield frame

    frames_total = write_dataset(target, name, fps, _features(spec, first, video), (episode_frames(t, s) for t, s in selected))
    return {
        "suite": suite_name,
        "episodes": len(selected),
        "frames": frames_total,
        "fps": fps,
        "storage": "video" if video else "png",
        "spec": spec.as_dict(),
        "tasks": per_task,
    }
