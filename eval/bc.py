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

import eval  # noqa: F401  (headless rendering, offline hub)
from eval.features import DemoData, history_indices, load_demos, load_frames, policy_inputs
from eval.policy import action_error, make_policy
from eval.records import BCRecord, Episode, load_records, write_record
from eval.rollout import EnvPool, EnvSpec, PolicyAgent, episode_seeds, summarize
from eval.suites.base import SUITES, SuiteProtocol, get_suite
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
    if not config.protocol_file:
        SUITES.get(config.suite)  # an unknown suite: the error lists the known ones (and the closest name)
    source = config.protocol_file or f"suites/{config.suite}/{config.profile}"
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
    from eval.controls import control_encoder, is_control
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
                            f"(collect them with `stp demos --task {task} --root {demos / task}`)")


def check_demos(root: Path, protocol: SuiteProtocol) -> None:
    """The demos must be rendered like the rollouts will be: same cameras at the protocol's image size, and
    the same renderer settings (the render version `stp demos` records in meta/stp_demos.json)."""
    from eval.features import image_key, read_info

    summary = Path(root) / "meta" / "stp_demos.json"
    expected = protocol.render.version(protocol.suite)
    recorded = json.loads(summary.read_text()).get("spec", {}).get("render_version") if summary.is_file() else None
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
    data.pop("tasks", None)
    data.pop("seeds", None)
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
    progress: bool = True,
    desc: str = "bc",
) -> list[float]:
    """MSE behaviour cloning with Adam; calls `on_evaluate(epoch, train_loss)` at `eval_epochs`.

    `features(rows)` gives the policy inputs of demo rows (cached embeddings, or the encoder for
    fine-tuning). Returns the mean training loss of every epoch.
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
    for epoch in bar(range(1, epochs + 1), desc=desc, unit="epoch", progress=progress, leave=False):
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
    from eval.features import dataset_fingerprint, default_cache_dir

    out = Path(config.out)
    root = demo_root(config.demos, task)
    mode = "finetune" if config.finetune else "frozen"
    proto = protocol_record(protocol)
    demos_hash = dataset_fingerprint(root)[:16]
    done = completed_runs(results)
    pending = [s for s in seeds if run_id(encoder_info, task, s, mode, config.profile, proto, demos_hash) not in done]
    for seed in seeds:
        if seed not in pending:
            log.info("%s seed %d: complete in %s, skipped", task, seed, results)
    if not pending:
        return []
    check_demos(root, protocol)
    check_demo_seeds(root, task, protocol, seeds)
    if protocol.metric == "score" and protocol.score == "expert":
        protocol.expert_return(task)  # fail before any work when the protocol lacks it
    cache_dir = Path(config.cache_dir) if config.cache_dir else default_cache_dir()
    demos = load_demos(encoder, root, protocol.cameras, cache_dir, encoder_info["hash"], progress=config.progress, task=task)
    if demos.num_episodes < protocol.num_demos:
        log.warning("%s: %s has %d demos, the protocol asks for %d; using all", task, root, demos.num_episodes, protocol.num_demos)
    heldout = _heldout_episodes(demos, protocol.num_demos)
    demos = demos.first_episodes(protocol.num_demos)
    log.info("%s: %d demos, %d frames from %s (embedding cache %s: %s)", task, demos.num_episodes, len(demos.actions), root,
             "hit" if all(demos.cache_hits.values()) else "miss", ", ".join(str(p) for p in demos.cache_files.values()))
    frames = load_frames(root, protocol.cameras) if config.finetune else None
    # State and blind rows render nothing (their rollouts read the state; frames would only cost time).
    rendered = tuple(protocol.cameras) if getattr(encoder, "uses_images", True) or config.videos else ()
    spec = EnvSpec(config.suite, task, rendered, protocol.image_size, protocol.render)
    records: list[dict[str, Any]] = []
    with EnvPool(spec, config.workers) as pool:
        if pool.action_dim != demos.actions.shape[1]:
            raise DataError(f"{root}: actions have {demos.actions.shape[1]} dims, the {task} env has {pool.action_dim}")
        for seed in pending:
            records += _run_seed(config, protocol, encoder, encoder_info, task, seed, demos, frames, pool, results,
                                 mode, proto, run_id(encoder_info, task, seed, mode, config.profile, proto, demos_hash), device, out,
                                 first_seed=seeds[0], demos_hash=demos_hash, heldout=heldout)
    return records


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


def _run_seed(config, protocol, encoder, encoder_info, task, seed, demos, frames, pool, results, mode, proto, rid, device, out,
              first_seed=None, demos_hash=None, heldout=None):
    """Train and evaluate one policy per view set (`view_sets`); one record per evaluation epoch, its
    numbers the mean over the view sets (per view in `view_results` when there are several)."""
    start = time.perf_counter()
    views = view_sets(protocol, encoder)
    seeds = episode_seeds(seed, protocol.episodes)
    marks = evaluation_epochs(protocol.bc_epochs, protocol.bc_eval_every)
    evaluations: dict[int, dict[str, tuple[dict[str, Any], float, float]]] = {}
    errors: dict[int, list[float]] = {}  # epoch -> held-out action error of each view's policy (eval/probe.py)
    records = []

    def finish_evaluation(epoch: int) -> None:
        done = evaluations[epoch]
        summaries = [summary for summary, _, _ in done.values()]
        mean = {k: float(np.mean([summary[k] for summary in summaries])) for k in SUMMARY_KEYS}
        record = BCRecord(
            run_id=rid, encoder=encoder_info, mode=mode, suite=config.suite, task=task, seed=seed, views=protocol.views,
            cameras=list(protocol.cameras), episodes=protocol.episodes, episode_seeds=[seeds[0], seeds[-1]], epoch=epoch,
            epochs=protocol.bc_epochs, final=epoch == protocol.bc_epochs, metric=protocol.metric,
            **({"score_kind": protocol.score, "expert_return": protocol.expert_returns.get(task)} if protocol.metric == "score" else {}),
            value=mean["value"], success=mean["success"], success_any=mean["success_any"], score=mean["score"],
            return_=mean["return"], episode_length=mean["episode_length"],
            train_loss=float(np.mean([loss for _, loss, _ in done.values()])),
            heldout_action_error=float(np.mean(errors[epoch])) if errors.get(epoch) else None,
            heldout_episodes=heldout.num_episodes if heldout is not None else 0, wall_time=time.perf_counter() - start,
            eval_time=float(sum(seconds for _, _, seconds in done.values())), profile=config.profile,
            demos={"root": str(demos.root), "hash": demos_hash, "episodes": demos.num_episodes, "frames": int(len(demos.actions))},
            lr=lr, batch_size=batch_size, workers=config.workers, threads=config.threads, protocol=proto,
            render=pool.spec.render_version, rollout_schedule=pool.schedule(protocol.episodes),
            time=time.strftime("%Y-%m-%dT%H:%M:%S%z"), episode_results=episode_means(summaries))
        if len(views) > 1:
            record.view_results = {view: {k: summary[k] for k in SUMMARY_KEYS} for view, (summary, _, _) in done.items()}
        write_record(results, record)
        records.append(record.to_json())
        write_scalars(out / "tb" / task / f"seed{seed}", records[-1])
        log.info("%s seed %d epoch %d: %s %.1f (success_any %.1f, return %.1f), loss %.5f, eval %.1fs%s",
                 task, seed, epoch, protocol.metric, record.value, record.success_any, record.return_,
                 record.train_loss, record.eval_time, f" (mean of views {list(done)})" if len(views) > 1 else "")

    for cameras in views:
        torch.manual_seed(seed)
        np.random.seed(seed)
        if config.finetune:
            run_encoder = copy.deepcopy(encoder).to(device).requires_grad_(True).train()
            features = FineTuneFeatures(run_encoder, frames, demos, cameras, protocol.history_window, protocol.use_proprio)
            with torch.no_grad():
                input_dim = features(torch.arange(2)).shape[1]
            lr, batch_size = protocol.finetune_lr, protocol.finetune_batch_size
        else:
            run_encoder = encoder.to(device)
            inputs = demos.inputs(cameras, protocol.history_window, protocol.use_proprio)
            features = inputs.__getitem__
            input_dim = inputs.shape[1]
            lr, batch_size = protocol.bc_lr, protocol.bc_batch_size
        policy = make_policy(protocol.bc_policy, input_dim, demos.actions.shape[1], protocol.bc_small_init).to(device)
        parameters = [{"params": policy.parameters(), "lr": lr}]
        if config.finetune:
            parameters.append({"params": run_encoder.parameters(), "lr": lr})
        agent = PolicyAgent(run_encoder, policy, cameras, protocol.history_window, protocol.use_proprio)
        view = "+".join(cameras)

        def on_evaluate(epoch: int, train_loss: float) -> None:
            eval_start = time.perf_counter()
            policy.eval()
            run_encoder.eval()
            record_videos = config.videos if epoch == protocol.bc_epochs and seed == first_seed and cameras == views[0] else 0
            episodes = pool.evaluate(agent, seeds, protocol.horizon, progress=config.progress,
                                     record_episodes=record_videos)
            summary = summarize(episodes, protocol.metric, functools.partial(protocol.normalised_score, task))
            if heldout is not None and not config.finetune:
                held = heldout.inputs(cameras, protocol.history_window, protocol.use_proprio)
                errors.setdefault(epoch, []).append(action_error(policy, held, heldout.actions))
            if record_videos:
                save_videos(episodes, out / "videos", encoder_info["name"], task)
            if config.finetune:
                run_encoder.train()
            evaluations.setdefault(epoch, {})[view] = (summary, train_loss, time.perf_counter() - eval_start)
            if len(evaluations[epoch]) == len(views):
                finish_evaluation(epoch)

        desc = f"{task} seed {seed}" + (f" view {view}" if len(views) > 1 else "")
        losses = train_bc(features, demos.actions, policy, parameters, protocol.bc_epochs, batch_size, seed, marks, on_evaluate,
                          config.progress, desc=desc)
        name = f"seed{seed}-{rid}.safetensors" if len(views) == 1 else f"seed{seed}_{view}-{rid}.safetensors"  # one file per run
        save_policy(out / "policies" / task / name, policy, {"run_id": rid, "input_dim": input_dim, "cameras": list(cameras),
                    "policy": protocol.bc_policy, "small_init": policy.small_init, "losses": losses})
    return records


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
    if config.finetune and info.get("control"):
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

