"""Behaviour cloning on a frozen encoder with periodic seeded evaluation (`stp bc`).

One run = one (encoder, suite, task, seed). The protocol (`configs/suites/{suite}/{profile}.yaml`,
a `SuiteProtocol`, plus `protocol_overrides`, shortcut `--set key=value`) gives the demos, cameras, history window,
proprio, BC epochs / batch / lr (STP paper Table 6), the evaluation cadence and the rollouts.
Training is the reference's: MSE on actions, Adam, `max(1, N // batch)` minibatches per epoch
(here drawn as a shuffled pass, not with replacement). The policy is evaluated every
`bc_eval_every` epochs and after the last one on `episodes` seeded episodes (`base seed + ep`),
and each evaluation is appended to `{out}/results.jsonl` as it comes. A run whose final record is
already in that file is skipped, so an interrupted sweep resumes where it stopped.

Every encoder is loaded at the protocol's `encoder_image_size`, so all encoders of a comparison see
the same pixels and tokens; demos whose episode seeds are evaluation seeds are refused. With
`views: per_view` each camera gets its own policy and a record holds the mean over the views.

The paper's other rows: `--finetune` trains the encoder end to end with the policy (its own lr and
batch from the protocol: `finetune_lr`, `finetune_batch_size`), and `--encoder random:<arch>`
(e.g. `random:vit_tiny_patch16`, optionally `:<image_size>`) is the random-init floor of the same
architecture (weights seeded 0, the same for every BC seed).
"""

from __future__ import annotations

import argparse
import copy
import functools
import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from eval.collect import demo_summary, expert_success_rate
from eval.controls import CONTROLS
from eval.features import DemoData, history_indices, load_demos, load_frames, policy_inputs
from eval.policy import action_error, make_policy
from eval.records import DEMO_RECIPE, BCRecord, Episode, load_records, write_record
from eval.rollout import EnvPool, EnvSpec, PolicyAgent, episode_seeds, summarize
from eval.suites.base import SuiteProtocol, get_suite
from stp.config import Shortcut, add_config_arguments, config_from_args, load_config, save_config, to_dict
from stp.data.lerobot import open_dataset
from stp.errors import ConfigError, DataError
from stp.io import atomic_write, file_lock, read_jsonl, writable_folder

log = logging.getLogger("stp.bc")


@dataclass
class BCConfig:
    """What `stp bc` runs (configs/bc/default.yaml + overrides); saved as {out}/config.yaml next to the resolved protocol."""

    encoder: str  # checkpoint path, FORMAT:PATH or random:<arch>[:<image_size>] (docs/encoders.md)
    demos: str  # a LeRobot dataset, or a folder of them named by task (demos/{suite}/{task})
    out: str = "runs/bc"  # run folder: config.yaml, bc.log, results.jsonl, policies/
    suite: str = "metaworld"  # metaworld | dmcontrol | kitchen (or a registered suite)
    profile: str = "cpu"  # protocol configs/suites/{suite}/{profile}.yaml: cpu or gpu
    protocol_file: str = ""  # a SuiteProtocol YAML instead of configs/suites/{suite}/{profile}.yaml
    protocol_overrides: tuple[str, ...] = ()  # SuiteProtocol key=value, e.g. ("bc_epochs=10", "episodes=2")
    tasks: tuple[str, ...] = ()  # default: the protocol's tasks
    seeds: tuple[int, ...] = ()  # default: the protocol's seeds
    name: str = ""  # encoder name in results (default: from the checkpoint)
    encoder_options: dict[str, Any] = field(default_factory=dict)  # the format's load options, e.g. {model: ..., pool: mean}
    videos: int = 0  # MP4s of the first k episodes of the final evaluation + a PNG grid, under {out}/videos/ (first seed)
    finetune: bool = False  # train the encoder end to end (protocol finetune_lr / finetune_batch_size)
    workers: int = 2  # env worker processes (0: envs in this process)
    cache_dir: str = ""  # embedding cache (default: $STP_CACHE/embeddings, see stp.io.cache_root)
    device: str = "auto"  # auto (CUDA if available) | cpu | cuda[:N]
    amp: str = "auto"  # frozen-encoder inference precision: auto (bf16 on CUDA / AMX CPUs, else fp32) | bf16 | fp16 | none
    threads: int = 1  # torch intra-op threads for embedding and BC training: float sums, and so the trained policy,
    #                   depend on it; fixed so a run gives the same policy from `stp bc`, `stp demo` or a sweep job
    progress: bool = True  # progress bars (never when the output is not a terminal)


def load_protocol(config: BCConfig) -> SuiteProtocol:
    source = config.protocol_file or get_suite(config.suite).protocol_source(config.profile)
    protocol = load_config(SuiteProtocol, source, list(config.protocol_overrides))
    if protocol.suite != config.suite:
        raise ConfigError(f"protocol {source} is for suite {protocol.suite!r}, not {config.suite!r}")
    return protocol


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def build_encoder(spec: str, image_size: int, name: str = "", precision: str = "fp32",
                  options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
    """(encoder, {"name", "path", "hash", "precision", "image_size", "patch_size", "num_tokens"[, "settings"]}) for a
    checkpoint path, `FORMAT:PATH` or `random:<arch>[:<image_size>]`, loaded at `image_size` (the protocol's
    encoder_image_size), whatever the size a checkpoint was trained at, so every encoder of a comparison sees the
    same pixels and tokens. Formats with a fixed input (MaskViT's tokenizer) and an explicit `random:ARCH:SIZE`
    keep theirs; the record says what each encoder saw. `settings`: format, pooling, architecture of foreign encoders."""
    from eval.controls import POSITIVE, control_encoder, is_control
    from stp.formats import load_encoder, split_spec

    if is_control(spec):  # state / blind / pixels rows (eval/controls.py)
        encoder = control_encoder(spec)
        return encoder, encoder.info(name)
    fmt, path = split_spec(spec)
    options = dict(options or {})
    requested = int(options.pop("image_size", image_size))  # encoder_options.image_size overrides the protocol's
    encoder = load_encoder(spec, image_size=requested, **options)
    path = None if fmt is not None and fmt.name == "random" else (str(Path(path).resolve()) if Path(path).exists() else str(path))
    encoder.set_precision(precision)  # the hash covers it (unless fp32)
    grid = tuple(getattr(encoder.backbone, "grid_size", (0, 0)))
    info = {"name": name or encoder.name, "path": path, "hash": encoder.fingerprint, "precision": precision,
            "image_size": encoder.image_size, "patch_size": encoder.image_size // grid[0] if grid[0] else None,
            "num_tokens": grid[0] * grid[1] or None}
    if getattr(encoder, "settings", None):
        info["settings"] = encoder.settings
    if encoder.objective == "state":  # a checkpoint of the supervised state objective (configs/pretrain/cpu_state)
        info["control"] = POSITIVE
    if encoder.image_size != image_size:
        log.warning("encoder %s takes %d px, not the protocol's encoder_image_size %d: its results are not comparable "
                    "pixel for pixel with encoders at %d px", info["name"], encoder.image_size, image_size, image_size)
    return encoder, info


def demo_root(demos: str | Path, task: str) -> Path:
    """`demos` itself if it is a dataset, else `demos/{task}` (the layout `stp demos` writes)."""
    demos = Path(demos)
    for root in (demos, demos / task):
        if (root / "meta" / "info.json").is_file():
            return root
    raise DataError(f"no demo dataset for task {task!r}: neither {demos} nor {demos / task} has meta/info.json "
                            f"(collect them with `stp demos --task {task} --root {demos}`, which writes {demos / task})")


def check_demos(root: Path, protocol: SuiteProtocol) -> None:
    """The demos must be rendered like the rollouts will be: same cameras at the protocol's image size, and
    the same renderer settings (the render version `stp demos` records in meta/stp_demos.json)."""
    from eval.features import image_key, read_info

    expected = protocol.render.version(protocol.suite)
    recorded = (demo_summary(root) or {}).get("spec", {}).get("render_version")
    if recorded is None:
        log.warning("%s: no render version recorded (not collected by this version of `stp demos`); the rollouts use %s",
                    root, expected)
    elif recorded != expected:
        raise DataError(f"{root}: demos were rendered with '{recorded}' but the rollouts render with '{expected}'; "
                        "collect the demos again with the protocol's render settings (`stp demos ... --overwrite`)")
    features = read_info(root)["features"]
    for camera in protocol.cameras:
        feature = features.get(image_key(camera))
        if feature is None:
            raise DataError(f"{root}: no frames of camera {camera!r} (protocol cameras {list(protocol.cameras)})")
        if tuple(feature["shape"][:2]) != (protocol.image_size, protocol.image_size):
            raise DataError(f"{root}: {camera} frames are {feature['shape'][:2]} but the protocol renders rollouts at "
                             f"{protocol.image_size} px; collect demos at that size or --set image_size={feature['shape'][0]}")


def check_demo_seeds(root: Path, task: str, protocol: SuiteProtocol, seeds: Sequence[int]) -> None:
    """Demos must not show the evaluation scenes: no `episode_seed` of `task`'s demos may be one of the
    evaluation episode seeds (`base + ep` for each base seed in `seeds`)."""
    from eval.features import read_columns, task_rows

    dataset = open_dataset(root)
    if "episode_seed" not in dataset.meta.features:
        log.warning("%s has no episode_seed column (not written by `stp demos`): cannot check that its scenes "
                    "are not evaluation scenes", root)
        return
    columns = read_columns(dataset, ["episode_seed", "task_index"])
    demo_seeds = columns["episode_seed"].reshape(-1)
    if task in dataset.meta.tasks.index:  # a multi-task dataset: this task's scenes
        demo_seeds = demo_seeds[task_rows(dataset, task, columns["task_index"])]
    overlap = sorted(set(demo_seeds.tolist()) & set(protocol.evaluation_seeds(tuple(seeds))))
    if overlap:
        shown = ", ".join(map(str, overlap[:10])) + (f", ... ({len(overlap)} seeds)" if len(overlap) > 10 else "")
        raise DataError(f"{root}: {task} demos use evaluation episode seeds {shown} (base seeds {list(seeds)} x "
                        f"{protocol.episodes} episodes); collect demos from other seeds, e.g. `stp demos` with its "
                        f"default base_seed (the protocol's demo_base_seed {protocol.demo_base_seed})")


# Protocol fields added after records existed: left out of a record (and so of its run_id) at their default,
# so runs recorded before them still resume.
LATER_FIELDS = {"score": "return/10", "expert_returns": {}, "demo_min_fraction": 0.0, "demo_expert": ""}


def protocol_record(protocol: SuiteProtocol) -> dict[str, Any]:
    data = to_dict(protocol)
    for key in ("tasks", "seeds", *DEMO_RECIPE):
        data.pop(key, None)
    for key, default in LATER_FIELDS.items():
        if data.get(key) == default:
            data.pop(key, None)
    return data


def run_id(encoder_info: dict[str, Any], task: str, seed: int, mode: str, profile: str, protocol: dict[str, Any], demos_hash: str) -> str:
    key = json.dumps([encoder_info["hash"], task, seed, mode, profile, protocol, demos_hash], sort_keys=True)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def completed_runs(path: Path) -> set[str]:
    """run_ids with a final record in a results JSONL file (a line cut by a kill is redone)."""
    return {record.run_id for record in load_records(path) if record.final}


def evaluation_epochs(epochs: int, every: int) -> list[int]:
    """Every `every`-th epoch and the last (the reference evaluates at epoch % 5 == 0 and the end)."""
    marks = set(range(every, epochs + 1, every)) if every > 0 else set()
    return sorted(marks | {epochs})


class FineTuneFeatures:
    """Policy inputs computed with gradients through the encoder from the demo frames (E2E fine-tuning)."""

    def __init__(self, encoder: Any, frames: dict[str, np.ndarray], demos: DemoData, cameras: Sequence[str], k: int, use_proprio: bool):
        self.encoder, self.frames, self.cameras = encoder, frames, tuple(cameras)
        self.window = demos.rows[history_indices(demos.episode_index, k)]  # (N, k) dataset rows
        self.proprio = demos.proprio if use_proprio else None

    def __call__(self, rows: torch.Tensor) -> torch.Tensor:
        index = self.window[rows]
        windows = []
        for camera in self.cameras:
            frames = self.frames[camera][index.reshape(-1).numpy()]
            embeddings = self.encoder(self.encoder.preprocess(frames))
            windows.append(embeddings.view(index.shape[0], index.shape[1], -1))
        proprio = self.proprio[rows].to(windows[0].device) if self.proprio is not None else None
        return policy_inputs(windows, proprio)


def train_bc(
    features: Callable[[torch.Tensor], torch.Tensor],
    actions: torch.Tensor,
    policy: torch.nn.Module,
    parameters: list[dict[str, Any]],
    epochs: int,
    batch_size: int,
    seed: int,
    eval_epochs: Sequence[int],
    on_evaluate: Callable[[int, float], None],
    desc: str | None = "bc",
) -> list[float]:
    """MSE behaviour cloning with Adam; calls `on_evaluate(epoch, train_loss)` at `eval_epochs`.

    `features(rows)` gives the policy inputs of demo rows (cached embeddings, or the encoder for
    fine-tuning); `desc` labels the progress bar (None: no bar). Returns the mean training loss of every epoch.
    """
    from stp.progress import bar

    optimizer = torch.optim.Adam(parameters)
    n = actions.shape[0]
    if n < 2:
        raise DataError(f"BC needs at least 2 demo frames, got {n}")
    steps = max(1, n // batch_size)
    generator = torch.Generator().manual_seed(seed)
    device = next(policy.parameters()).device
    losses = []
    for epoch in bar(range(1, epochs + 1), desc=desc or "bc", unit="epoch", progress=desc is not None, leave=False):
        policy.train()
        order = torch.randperm(n, generator=generator)
        total = 0.0
        for step in range(steps):
            rows = order[step * batch_size : (step + 1) * batch_size]
            loss = F.mse_loss(policy(features(rows).to(device)), actions[rows].to(device))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item()
        losses.append(total / steps)
        if epoch in eval_epochs:
            on_evaluate(epoch, losses[-1])
    return losses


@dataclass
class BCRun:
    """One task's BC runs: what every BC seed of it shares, built once by `run_task` (the demos, the
    held-out demos, the frames for fine-tuning, the env pool) and passed whole instead of field by field."""

    config: BCConfig
    protocol: SuiteProtocol
    encoder: Any
    encoder_info: dict[str, Any]
    task: str
    seeds: list[int]  # the task's base seeds; the first one's final evaluation records the videos
    results: Path
    device: torch.device
    demos_hash: str = ""
    expert_success_rate: float | None = None  # the expert's, in the demo collection (meta/stp_demos.json)
    demos: DemoData | None = None
    heldout: DemoData | None = None  # the demo episodes after num_demos (for heldout_action_error)
    frames: dict[str, np.ndarray] | None = None  # fine-tuning: the demo frames per camera
    pool: EnvPool | None = None

    @property
    def mode(self) -> str:
        return "finetune" if self.config.finetune else "frozen"

    @functools.cached_property
    def proto(self) -> dict[str, Any]:
        return protocol_record(self.protocol)

    @property
    def out(self) -> Path:
        return Path(self.config.out)

    def run_id(self, seed: int) -> str:
        return run_id(self.encoder_info, self.task, seed, self.mode, self.config.profile, self.proto, self.demos_hash)

    def env_spec(self) -> EnvSpec:
        """State and blind rows render nothing (their rollouts read the state; frames would only cost time)."""
        images = getattr(self.encoder, "uses_images", True) or self.config.videos
        cameras = tuple(self.protocol.cameras) if images else ()
        return EnvSpec(self.config.suite, self.task, cameras, self.protocol.image_size, self.protocol.render)


def run_task(
    config: BCConfig,
    protocol: SuiteProtocol,
    encoder: Any,
    encoder_info: dict[str, Any],
    task: str,
    seeds: Sequence[int],
    results: Path,
    device: torch.device,
) -> list[dict[str, Any]]:
    """Every pending seed of one task: embed (cached) demos, train, evaluate, append records."""
    from eval.features import dataset_fingerprint

    run = BCRun(config, protocol, encoder, encoder_info, task, [int(s) for s in seeds], results, device)
    root = demo_root(config.demos, task)
    run.demos_hash = dataset_fingerprint(root)[:16]
    done = completed_runs(results)
    pending = [s for s in run.seeds if run.run_id(s) not in done]
    for seed in sorted(set(run.seeds) - set(pending)):
        log.info("%s seed %d: complete in %s, skipped", task, seed, results)
    if not pending:
        return []
    load_run_demos(run, root)
    records: list[dict[str, Any]] = []
    with EnvPool(run.env_spec(), config.workers) as run.pool:
        if run.pool.action_dim != run.demos.actions.shape[1]:
            raise DataError(f"{root}: actions have {run.demos.actions.shape[1]} dims, the {task} env has {run.pool.action_dim}")
        for seed in pending:
            records += run_seed(run, seed)
    return records


def load_run_demos(run: BCRun, root: Path) -> None:
    """Check the demos against the protocol, embed them (cached) and keep the first num_demos episodes."""
    from eval.features import default_cache_dir

    config, protocol, task = run.config, run.protocol, run.task
    check_demos(root, protocol)
    check_demo_seeds(root, task, protocol, run.seeds)
    run.expert_success_rate = expert_success_rate(root, task)
    if protocol.metric == "score" and protocol.score == "expert":
        protocol.expert_return(task)  # fail before any work when the protocol lacks it
    cache_dir = Path(config.cache_dir) if config.cache_dir else default_cache_dir()
    demos = load_demos(run.encoder, root, protocol.cameras, cache_dir, run.encoder_info["hash"], progress=config.progress, task=task)
    if demos.num_episodes < protocol.num_demos:
        log.warning("%s: %s has %d demos, the protocol asks for %d; using all", task, root, demos.num_episodes, protocol.num_demos)
    run.heldout = _heldout_episodes(demos, protocol.num_demos)
    run.demos = demos.first_episodes(protocol.num_demos)
    log.info("%s: %d demos, %d frames from %s (embedding cache %s: %s)", task, run.demos.num_episodes, len(run.demos.actions),
             root, "hit" if all(demos.cache_hits.values()) else "miss", ", ".join(str(p) for p in demos.cache_files.values()))
    run.frames = load_frames(root, protocol.cameras) if config.finetune else None


def _heldout_episodes(demos: DemoData, num_demos: int) -> DemoData | None:
    """The episodes after the protocol's first `num_demos` (held out for `heldout_action_error`), or None."""
    episodes = torch.unique_consecutive(demos.episode_index)
    if len(episodes) <= num_demos:
        return None
    return demos.select(torch.isin(demos.episode_index, episodes[num_demos:]))


SUMMARY_KEYS = ("value", "success", "success_any", "score", "return", "episode_length")


def episode_means(summaries: Sequence[dict[str, Any]]) -> list[Episode]:
    """The episodes of one evaluation in seed order; with several view sets, each episode's mean over them."""
    details = [summary["episodes_detail"] for summary in summaries]  # per view, episodes in seed order
    if len(details) == 1:
        return [Episode(r["seed"], r["success"], r["success_any"], round(r["episode_return"], 4), round(r["value"], 4))
                for r in details[0]]
    return [Episode(d[0]["seed"], float(np.mean([r["success"] for r in d])), float(np.mean([r["success_any"] for r in d])),
                    round(float(np.mean([r["episode_return"] for r in d])), 4), round(float(np.mean([r["value"] for r in d])), 4))
            for d in zip(*details)]


def view_sets(protocol: SuiteProtocol, encoder: Any = None) -> list[tuple[str, ...]]:
    """The camera sets that get a policy each: every camera alone ("per_view", R3M) or all together ("concat");
    a control row's own (state and blind: one, they do not depend on the camera)."""
    if hasattr(encoder, "views") and not getattr(encoder, "uses_images", True):
        return encoder.views(protocol.cameras)
    return [(camera,) for camera in protocol.cameras] if protocol.views == "per_view" else [tuple(protocol.cameras)]


def write_scalars(folder: Path, record: dict[str, Any]) -> None:
    """One evaluation as TensorBoard scalars (x: BC epoch): the metric, success_any, return, training loss."""
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(folder)) as writer:
        for key, tag in (("value", record["metric"]), ("success_any", "success_any"), ("return", "return"),
                         ("train_loss", "train_loss")):
            writer.add_scalar(f"bc/{tag}", record[key], record["epoch"])


@dataclass
class Evaluation:
    """One view set's policy evaluated once: the rollouts' summary (rollout.summarize) and how it was trained."""

    summary: dict[str, Any]
    train_loss: float
    seconds: float
    lr: float
    batch_size: int
    action_error: float | None = None  # on the held-out demos (eval/probe.py), when there are some


def build_record(run: BCRun, seed: int, epoch: int, evaluations: dict[str, Evaluation], wall_time: float,
                 timestamp: str) -> BCRecord:
    """The record of one evaluation epoch: the mean over the view sets' evaluations (each under `view_results`
    when there are several). Pure: everything comes from its arguments."""
    protocol, demos, done = run.protocol, run.demos, list(evaluations.values())
    mean = {k: float(np.mean([e.summary[k] for e in done])) for k in SUMMARY_KEYS}
    errors = [e.action_error for e in done if e.action_error is not None]
    seeds = episode_seeds(seed, protocol.episodes)
    record = BCRecord(
        run_id=run.run_id(seed), encoder=run.encoder_info, mode=run.mode, suite=run.config.suite, task=run.task, seed=seed,
        views=protocol.views, cameras=list(protocol.cameras), episodes=protocol.episodes, episode_seeds=[seeds[0], seeds[-1]],
        epoch=epoch, epochs=protocol.bc_epochs, final=epoch == protocol.bc_epochs, metric=protocol.metric,
        **({"score_kind": protocol.score, "expert_return": protocol.expert_returns.get(run.task)} if protocol.metric == "score" else {}),
        value=mean["value"], success=mean["success"], success_any=mean["success_any"], score=mean["score"],
        return_=mean["return"], episode_length=mean["episode_length"], train_loss=float(np.mean([e.train_loss for e in done])),
        heldout_action_error=float(np.mean(errors)) if errors else None,
        heldout_episodes=run.heldout.num_episodes if run.heldout is not None else 0, wall_time=wall_time,
        eval_time=float(sum(e.seconds for e in done)), profile=run.config.profile,
        demos={"root": str(demos.root), "hash": run.demos_hash, "episodes": demos.num_episodes, "frames": int(len(demos.actions)),
               **({} if run.expert_success_rate is None else {"expert_success_rate": run.expert_success_rate})},
        lr=done[-1].lr, batch_size=done[-1].batch_size, workers=run.config.workers, threads=run.config.threads,
        protocol=run.proto, render=run.pool.spec.render_version, rollout_schedule=run.pool.schedule(protocol.episodes),
        time=timestamp, episode_results=episode_means([e.summary for e in done]))
    if len(evaluations) > 1:
        record.view_results = {view: {k: e.summary[k] for k in SUMMARY_KEYS} for view, e in evaluations.items()}
    return record


def run_seed(run: BCRun, seed: int) -> list[dict[str, Any]]:
    """Train and evaluate one policy per view set (`view_sets`); one record per evaluation epoch, appended
    once every view set has been evaluated at that epoch."""
    start = time.perf_counter()
    views = view_sets(run.protocol, run.encoder)
    evaluations: dict[int, dict[str, Evaluation]] = {}
    records = []

    def evaluated(epoch: int, view: str, evaluation: Evaluation) -> None:
        evaluations.setdefault(epoch, {})[view] = evaluation
        if len(evaluations[epoch]) < len(views):
            return
        record = build_record(run, seed, epoch, evaluations[epoch], time.perf_counter() - start, time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        write_record(run.results, record)
        records.append(record.to_json())
        write_scalars(run.out / "tb" / run.task / f"seed{seed}", records[-1])
        log.info("%s seed %d epoch %d: %s %.1f (success_any %.1f, return %.1f), loss %.5f, eval %.1fs%s",
                 run.task, seed, epoch, run.protocol.metric, record.value, record.success_any, record.return_,
                 record.train_loss, record.eval_time, f" (mean of views {list(evaluations[epoch])})" if len(views) > 1 else "")

    for cameras in views:
        ViewTraining(run, seed, tuple(cameras), len(views) > 1, videos=cameras == views[0]).train(evaluated)
    return records


class ViewTraining:
    """One policy on one view set of one BC seed: trained by `train_bc`, evaluated at the protocol's epochs."""

    def __init__(self, run: BCRun, seed: int, cameras: tuple[str, ...], several_views: bool, videos: bool):
        self.run, self.seed, self.cameras, self.several_views = run, seed, cameras, several_views
        self.view = "+".join(cameras)
        self.videos = run.config.videos if videos and seed == run.seeds[0] else 0
        torch.manual_seed(seed)
        np.random.seed(seed)
        config, protocol, demos = run.config, run.protocol, run.demos
        if config.finetune:
            self.encoder = copy.deepcopy(run.encoder).to(run.device).requires_grad_(True).train()
            self.features = FineTuneFeatures(self.encoder, run.frames, demos, cameras, protocol.history_window, protocol.use_proprio)
            with torch.no_grad():
                self.input_dim = self.features(torch.arange(2)).shape[1]
            self.lr, self.batch_size = protocol.finetune_lr, protocol.finetune_batch_size
        else:
            self.encoder = run.encoder.to(run.device)
            inputs = demos.inputs(cameras, protocol.history_window, protocol.use_proprio)
            self.features, self.input_dim = inputs.__getitem__, inputs.shape[1]
            self.lr, self.batch_size = protocol.bc_lr, protocol.bc_batch_size
        self.policy = make_policy(protocol.bc_policy, self.input_dim, demos.actions.shape[1], protocol.bc_small_init).to(run.device)
        self.heldout = None  # the held-out demo inputs of the action error (frozen embeddings: built once)
        if run.heldout is not None and not config.finetune:
            self.heldout = run.heldout.inputs(cameras, protocol.history_window, protocol.use_proprio)
        self.agent = PolicyAgent(self.encoder, self.policy, cameras, protocol.history_window, protocol.use_proprio)

    def train(self, evaluated: Callable[[int, str, Evaluation], None]) -> None:
        """Train (evaluating at the protocol's epochs, each result to `evaluated`), then save the policy."""
        run, protocol = self.run, self.run.protocol
        parameters = [{"params": self.policy.parameters(), "lr": self.lr}]
        if run.config.finetune:
            parameters.append({"params": self.encoder.parameters(), "lr": self.lr})
        desc = f"{run.task} seed {self.seed}" + (f" view {self.view}" if self.several_views else "")
        losses = train_bc(self.features, run.demos.actions, self.policy, parameters, protocol.bc_epochs, self.batch_size,
                          self.seed, evaluation_epochs(protocol.bc_epochs, protocol.bc_eval_every),
                          lambda epoch, loss: evaluated(epoch, self.view, self.evaluate(epoch, loss)),
                          desc=desc if run.config.progress else None)
        rid = run.run_id(self.seed)  # one file per run
        name = f"seed{self.seed}_{self.view}-{rid}.safetensors" if self.several_views else f"seed{self.seed}-{rid}.safetensors"
        save_policy(run.out / "policies" / run.task / name, self.policy, {
            "run_id": rid, "input_dim": self.input_dim, "cameras": list(self.cameras),
            "policy": protocol.bc_policy, "small_init": self.policy.small_init, "losses": losses})

    def evaluate(self, epoch: int, train_loss: float) -> Evaluation:
        """The policy's rollouts on the BC seed's episode seeds (and its held-out action error)."""
        run, protocol = self.run, self.run.protocol
        start = time.perf_counter()
        self.policy.eval()
        self.encoder.eval()
        record = self.videos if epoch == protocol.bc_epochs else 0
        episodes = run.pool.evaluate(self.agent, episode_seeds(self.seed, protocol.episodes), protocol.horizon,
                                     progress=run.config.progress, record_episodes=record)
        summary = summarize(episodes, protocol.metric, functools.partial(protocol.normalised_score, run.task))
        error = None if self.heldout is None else action_error(self.policy, self.heldout, run.heldout.actions)
        if record:
            save_videos(episodes, run.out / "videos", run.encoder_info["name"], run.task)
        if run.config.finetune:
            self.encoder.train()
        return Evaluation(summary, train_loss, time.perf_counter() - start, self.lr, self.batch_size, error)


def save_videos(episodes: Sequence[Any], folder: Path, encoder_name: str, task: str) -> list[Path]:
    """`{folder}/{encoder}/{task}/`: an MP4 per recorded episode and grid.png (eval/videos.py)."""
    from eval.videos import write_videos

    safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in encoder_name)
    paths = write_videos(episodes, folder, safe, task)
    log.info("%s: %d rollout videos and a grid in %s", task, len(paths) - 1, folder / safe / task)
    return paths


def save_policy(path: Path, policy: torch.nn.Module, meta: dict[str, Any]) -> None:
    """The trained policy's state dict (safetensors, written to a temp file and renamed)."""
    from safetensors.torch import save_file

    tensors = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    with atomic_write(path) as tmp:
        save_file(tensors, tmp, metadata={"stp_bc": json.dumps(meta)})


UPSCALE_WARNING = 4  # warn when the encoder's input is this many times the rendered frame size or more


def check_tasks(config: BCConfig, tasks: Sequence[str], demos: bool = True) -> None:
    """Every task is one of the suite's and (with `demos`) has demos: checked before any folder is created."""
    get_suite(config.suite).check_tasks(tasks)
    for task in tasks if demos else ():
        root = demo_root(config.demos, task)
        held = _dataset_tasks(root)
        if held is not None and task not in held:
            raise DataError(f"{root}: no demos of task {task!r}; it holds {sorted(held)}")


def _dataset_tasks(root: Path) -> set[str] | None:
    """The task names of a LeRobot dataset (meta/tasks.parquet or tasks.jsonl), None if it records none."""
    import pandas as pd

    meta = Path(root) / "meta"
    if (meta / "tasks.parquet").is_file():
        frame = pd.read_parquet(meta / "tasks.parquet")
        return set(frame.index if "task" not in frame.columns else frame["task"])
    if (meta / "tasks.jsonl").is_file():
        return {record["task"] for record in read_jsonl(meta / "tasks.jsonl") if "task" in record}
    return None


def run_bc(config: BCConfig) -> list[dict[str, Any]]:
    """Run every (task, seed) of `config` not already complete; returns the new records. Runs into one
    --out wait for each other (a lock), so two never duplicate a record."""
    from stp.precision import resolve_precision

    protocol = load_protocol(config)
    if config.threads < 1:
        raise ConfigError(f"threads must be >= 1, got {config.threads}")
    tasks = list(config.tasks or protocol.tasks)
    check_tasks(config, tasks, demos=False)
    device = resolve_device(config.device)
    encoder, info = build_encoder(config.encoder, protocol.encoder_image_size, config.name,
                                  resolve_precision(config.amp, device), config.encoder_options)
    if config.finetune and info.get("control") in CONTROLS:  # the positive control is an image encoder: it may train
        raise ConfigError(f"--finetune needs an image encoder; {config.encoder!r} is a control row with nothing to train")
    check_tasks(config, tasks)
    out = writable_folder(config.out, "--out")
    with file_lock(out / ".bc.lock", "another `stp bc` into the same --out"):
        return _run_bc(config, protocol, out, encoder, info, device)


def _run_bc(config: BCConfig, protocol: SuiteProtocol, out: Path, encoder: Any, info: dict[str, Any],
            device: torch.device) -> list[dict[str, Any]]:
    handler = logging.FileHandler(out / "bc.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    previous_threads = torch.get_num_threads()
    try:
        torch.set_num_threads(config.threads)
        save_config(config, out / "config.yaml")
        save_config(protocol, out / "protocol.yaml")
        if info.get("image_size") and protocol.image_size * UPSCALE_WARNING <= info["image_size"]:
            log.warning("the %d px frames are upscaled %.0fx to the encoder's %d px: the policy sees interpolated pixels, "
                        "far from what the encoder was trained on (render the demos and rollouts larger: --set image_size=...)",
                        protocol.image_size, info["image_size"] / protocol.image_size, info["image_size"])
        tasks = list(config.tasks or protocol.tasks)
        seeds = [int(s) for s in (config.seeds or protocol.seeds)]
        log.info("bc: encoder %s (%s), %s tasks %s, seeds %s, mode %s, device %s", info["name"], info["hash"], config.suite,
                 tasks, seeds, "finetune" if config.finetune else "frozen", device)
        records = []
        for task in tasks:
            records += run_task(config, protocol, encoder, info, task, seeds, out / "results.jsonl", device)
        return records
    finally:
        torch.set_num_threads(previous_threads)
        log.removeHandler(handler)
        handler.close()


SHORTCUTS = (
    Shortcut("--encoder", "encoder", "checkpoint (folder/.pth/.safetensors), a pre-training run folder (its latest checkpoint), "
             "FORMAT:PATH or random:<arch>[:<image_size>]", metavar="ENCODER"),
    Shortcut("--demos", "demos", "a LeRobot demo dataset, or a folder of them per task (demos/{suite})", metavar="PATH"),
    Shortcut("--out", "out", "run folder: config.yaml, bc.log, results.jsonl, policies/", metavar="RUN_DIR"),
    Shortcut("--suite", "suite", "suite name"),
    Shortcut("--profile", "profile", "protocol configs/suites/{suite}/{profile}.yaml"),
    Shortcut("--task", "tasks", "task (default: the protocol's)", "append"),
    Shortcut("--seed", "seeds", "base seed (default: the protocol's)", "append", int),
    Shortcut("--set", "protocol_overrides", "protocol override KEY=VALUE, e.g. --set bc_epochs=10", "append", metavar="KEY=VALUE"),
    Shortcut("--name", "name", "encoder name in the results"),
    Shortcut("--finetune", "finetune", "train the encoder end to end (protocol finetune_lr / finetune_batch_size)", "true"),
    Shortcut("--videos", "videos", "save the first K episodes of the final evaluation as MP4 + a PNG grid", type=int, metavar="K"),
    Shortcut("--workers", "workers", "env worker processes for the rollouts (0: in this process)", type=int, metavar="N"),
    Shortcut("--amp", "amp", "frozen-encoder precision: auto (bf16 on CUDA and AMX / AVX512-BF16 CPUs, else fp32) | bf16 | fp16 | none"),
    Shortcut("--no-progress", "progress", "no progress bars", "false"),
)


STP_COMMANDS = {"bc": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """Train and evaluate behaviour cloning on a frozen encoder."""
    add_config_arguments(parser, "bc/default", SHORTCUTS, "encoder=random:vit_tiny_patch16 protocol_overrides=[episodes=2]", cls=BCConfig)
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    config = config_from_args(BCConfig, args)
    records = run_bc(config)
    finals = [r for r in records if r["final"]]
    for r in finals:
        print(f"{r['task']} seed {r['seed']}: {r['metric']} {r['value']:.1f} (best over evaluations "
              f"{max(x['value'] for x in records if x['run_id'] == r['run_id']):.1f})")
    print(f"results: {Path(config.out) / 'results.jsonl'} ({len(records)} new records)")
    return 0

