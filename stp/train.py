"""The one training loop of every objective (MAE, STP, MaskViT); the commands are in stp/pretrain.py.

The model contract is `TrainableModel` and its optional parts below (typing.Protocol, checked with
isinstance): `forward(batch)` returns a dict with a scalar "loss" (and other scalar metrics); the loop
gives it `batch["frames"]` (B, T, 3, H, W) from a `ClipDataset` and, for a `Masked` model (a
`num_patches` attribute), `batch["mask_noise"]` (B, T, L): uniform noise drawn from (seed, step,
micro-step) for the whole global batch and sliced per rank, so that masks do not depend on the number
of processes or on where a run was resumed. A `StepAware` model is told the optimizer step (0-based,
the one the batch contributes to) before every forward, e.g. to switch a loss term on at a given step;
resumed runs tell it the resumed step. A `PostStep` model's `after_optimizer_step(step)` runs after
every optimizer step (an EMA target network, BYOL / DINO style). A `Previewing` model draws the
reconstruction previews.

Recipe (MAE / STP): AdamW betas (0.9, 0.95), weight decay 0.05 except biases, norms, position
embeddings and tokens; lr = base_lr x effective_batch / 256; per-iteration linear warm-up then
cosine to min_lr; gradient accumulation; bf16 autocast on GPUs and AMX / AVX512-BF16 CPUs (`amp: auto`,
stp.precision); DDP under torchrun (NCCL on GPUs,
gloo on CPUs) on the same code path as one process.

Run folder:
    config.yaml          the resolved config
    metrics.jsonl        one record per logged step (appended), also TensorBoard events in tb/
    previews/            reconstruction previews (PNG) every `preview_every` steps
    checkpoints/step_*/  the last `keep_last` checkpoints (stp.checkpoint format + training_state.pt)
    train.log            the log
"""


from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import random
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol, runtime_checkable

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn

from stp.checkpoint import load_training_state, read_checkpoint, save_checkpoint
from stp.config import ConfigError, save_config, to_dict
from stp.data import make_loader
from stp.errors import CheckpointError, UserError
from stp.io import append_jsonl, writable_folder
from stp.models import objective_of
from stp.precision import DTYPES, autocast, resolve_precision
from stp.preview import save_preview
from stp.progress import bar
from stp.train_config import ModelConfig, OptimConfig, TrainConfig

log = logging.getLogger("stp.train")

__all__ = ["Loop", "Masked", "ModelConfig", "OptimConfig", "PostStep", "Previewing", "StepAware", "TrainConfig",
           "TrainableModel", "latest_checkpoint", "train", "train_one_epoch"]


# --------------------------------------------------------------------------------------------
# The model contract
# --------------------------------------------------------------------------------------------
@runtime_checkable
class TrainableModel(Protocol):
    """What every model gives the loop: the loss (and scalar metrics) of a batch."""

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]: ...


@runtime_checkable
class Masked(Protocol):
    """A model that masks patches: the loop adds `batch["mask_noise"]` (B, T, num_patches)."""

    num_patches: int


@runtime_checkable
class StepAware(Protocol):
    """A model told the optimizer step before every forward (e.g. a loss term switched on at a step)."""

    def set_step(self, step: int) -> None: ...


@runtime_checkable
class PostStep(Protocol):
    """A model updated after every optimizer step, `step` the steps done (e.g. an EMA target network)."""

    def after_optimizer_step(self, step: int) -> None: ...


@runtime_checkable
class Previewing(Protocol):
    """A model that draws reconstruction previews of a few samples (stp.preview.save_preview)."""

    def preview(self, batch: dict[str, torch.Tensor]) -> list[dict[str, torch.Tensor]]: ...


# --------------------------------------------------------------------------------------------
# Pieces of the loop
# --------------------------------------------------------------------------------------------
def param_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """No weight decay on biases, norms (1-D tensors), position embeddings and tokens."""
    skip = set(getattr(model, "no_weight_decay", lambda: set())())
    decay, no_decay = [], []
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        if param.ndim <= 1 or name in skip or name.endswith(("token", "pos_embed")) or "position" in name:
            no_decay.append(param)
        else:
            decay.append(param)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def learning_rate(step: int, peak: float, min_lr: float, warmup: int, total: int) -> float:
    """Linear warm-up over `warmup` optimizer steps, then half-cosine from `peak` to `min_lr` at `total`."""
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return min_lr + (peak - min_lr) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


class GlobalBatchSampler(torch.utils.data.Sampler[int]):
    """Per-epoch seeded permutation; global batch g is split into contiguous per-rank chunks, so one
    process with batch B*W sees exactly what W processes with batch B see. `start_batch` resumes."""

    def __init__(self, num_samples: int, batch_size: int, seed: int, rank: int = 0, world_size: int = 1, accum_iter: int = 1):
        self.num_samples = num_samples
        self.accum_iter = accum_iter
        self.batch_size = batch_size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.epoch = 0
        self.start_batch = 0

    @property
    def batches_per_epoch(self) -> int:
        """Micro-batches per epoch, a multiple of the accumulation so epochs end on an optimizer step."""
        batches = self.num_samples // (self.batch_size * self.world_size)
        return batches - batches % self.accum_iter

    def set_position(self, epoch: int, start_batch: int = 0) -> None:
        self.epoch, self.start_batch = epoch, start_batch

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        order = torch.randperm(self.num_samples, generator=generator)
        global_batch = self.batch_size * self.world_size
        for b in range(self.start_batch, self.batches_per_epoch):
            begin = b * global_batch + self.rank * self.batch_size
            yield from order[begin : begin + self.batch_size].tolist()

    def __len__(self) -> int:
        return (self.batches_per_epoch - self.start_batch) * self.batch_size


def mask_noise(seed: int, step: int, micro: int, shape: tuple[int, ...], rank: int, batch_size: int) -> torch.Tensor:
    """Uniform masking noise of this rank's slice of the global micro-batch."""
    generator = torch.Generator().manual_seed((seed * 1_000_003 + step) * 1_009 + micro)
    world_batch = shape[0]
    noise = torch.rand(shape, generator=generator)
    assert (rank + 1) * batch_size <= world_batch
    return noise[rank * batch_size : (rank + 1) * batch_size]


@dataclass
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed() -> tuple[Distributed, torch.device]:
    """torchrun sets WORLD_SIZE/RANK/LOCAL_RANK; NCCL on GPUs, gloo on CPUs. One process otherwise."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
    info = Distributed(int(os.environ.get("RANK", "0")), world_size, int(os.environ.get("LOCAL_RANK", "0")))
    if torch.cuda.is_available():
        torch.cuda.set_device(info.local_rank)
        return info, torch.device("cuda", info.local_rank)
    return info, torch.device("cpu")


def rng_state() -> dict[str, Any]:
    """Every generator's state as tensors and plain values (what torch.load(weights_only=True) reads)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    numpy_state = {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                   "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}
    state = {"torch": torch.get_rng_state(), "numpy": numpy_state, "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"]))
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def checkpoints_of(run_dir: Path) -> list[Path]:
    """The run's checkpoint folders with a training state, oldest first."""
    folders = sorted((Path(run_dir) / "checkpoints").glob("step_*"))
    return [f for f in folders if (f / "training_state.pt").is_file()]


def latest_checkpoint(run_dir: Path) -> Path | None:
    folders = checkpoints_of(run_dir)
    return folders[-1] if folders else None


RUN_FILES = ("checkpoints", "metrics.jsonl", "tb", "previews", "train.log")


def check_run_folder(cfg: TrainConfig, resume: bool = False, overwrite: bool = False) -> None:
    """Refuse to train into a run folder that already holds checkpoints unless resuming it or told to
    overwrite it (then its checkpoints, metrics, previews and log are deleted first); a resume must
    continue the same `init_from`. Called before anything is built or written, by the main process only: under
    torchrun the other ranks would otherwise race its deletion (and refuse a folder it is emptying)."""
    if os.environ.get("RANK", "0") != "0":
        return
    run_dir = Path(cfg.run_dir)
    existing = sorted((run_dir / "checkpoints").glob("step_*")) if (run_dir / "checkpoints").is_dir() else []
    if not existing:
        return
    if overwrite:
        log.warning("--overwrite: deleting the checkpoints, metrics and previews of %s", run_dir)
        for name in RUN_FILES:
            target = run_dir / name
            shutil.rmtree(target) if target.is_dir() else target.unlink(missing_ok=True)
        return
    if not resume:
        raise UserError(f"run folder {run_dir} already has checkpoints ({existing[-1].name}); pass --resume to continue "
                        "that run or --overwrite to delete it and start over (or choose another --run-dir)")
    config_path = existing[-1] / "config.json"
    try:
        before = json.loads(config_path.read_text()).get("init_from")
    except (OSError, json.JSONDecodeError):
        return  # a damaged last checkpoint: resume_from falls back to an older one
    if before != cfg.init_from:
        raise UserError(f"run folder {run_dir} was started from init_from={before!r}, not {cfg.init_from!r}: a resume "
                        "continues the same run; pass --overwrite to start over from the new checkpoint or choose another --run-dir")


TRAIN_LOG = "stp-train-log"  # the name of the root handler writing a run's train.log


def setup_logging(run_dir: Path, is_main: bool) -> None:
    """The run's train.log, in place of any earlier run's in this process (the benchmark trains several in one)."""
    if not is_main:
        return
    close_logging()
    handler = logging.FileHandler(run_dir / "train.log")
    handler.set_name(TRAIN_LOG)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.INFO)


def close_logging() -> None:
    """Stop writing to the run's train.log: what this process logs later is not that run's."""
    root = logging.getLogger()
    for handler in [h for h in root.handlers if h.get_name() == TRAIN_LOG]:
        root.removeHandler(handler)
        handler.close()


# --------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------
@dataclass
class Schedule:
    """Steps and learning rates of a run: accumulation, effective batch, warm-up, peak lr."""

    accum: int
    effective_batch: int
    steps_per_epoch: int
    total_steps: int
    warmup: int
    peak_lr: float
    min_lr: float
    requested_warmup: int = 0  # warm-up steps asked for (warmup is clipped to total_steps)

    def lr(self, step: int) -> float:
        return learning_rate(step, self.peak_lr, self.min_lr, self.warmup, self.total_steps)


def make_schedule(cfg: TrainConfig, num_samples: int, world_size: int) -> Schedule:
    accum = cfg.accum_iter
    if cfg.effective_batch_size is not None:
        per_step = cfg.batch_size * world_size
        if cfg.effective_batch_size % per_step:
            raise ConfigError(
                f"effective_batch_size {cfg.effective_batch_size} is not a multiple of batch_size x processes = {per_step}"
            )
        accum = cfg.effective_batch_size // per_step
    effective_batch = cfg.batch_size * world_size * accum
    batches = GlobalBatchSampler(num_samples, cfg.batch_size, cfg.seed, 0, world_size, accum).batches_per_epoch
    if batches < accum:
        raise ConfigError(f"the dataset has {num_samples} samples per epoch: fewer than one effective batch of {effective_batch}")
    steps_per_epoch = batches // accum
    total_steps = cfg.max_steps or max(1, int(round(cfg.epochs * steps_per_epoch)))
    warmup = cfg.optim.warmup_steps if cfg.optim.warmup_steps is not None else int(cfg.optim.warmup_epochs * steps_per_epoch)
    peak_lr = cfg.optim.lr if cfg.optim.lr is not None else cfg.optim.base_lr * effective_batch / 256
    return Schedule(accum, effective_batch, steps_per_epoch, total_steps, min(warmup, total_steps), peak_lr, cfg.optim.min_lr,
                    warmup)


@dataclass
class Progress:
    """Where a run is: optimizer steps done, epoch, micro-batches of this epoch done (what resuming restores)."""

    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0


class MetricLogger:
    """Running means of the model's metrics over the logged steps -> metrics.jsonl, TensorBoard, the bar."""

    def __init__(self, run_dir: Path, dist_info: Distributed, total_steps: int, start_step: int, objective: str,
                 precision: str = "fp32", progress: bool = True, cfg: TrainConfig | None = None):
        self.path = run_dir / "metrics.jsonl"
        self.precision = precision
        self.dist_info = dist_info
        self.writer = None
        self.wandb = None
        if dist_info.is_main:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tb"))
            if cfg is not None and cfg.wandb != "off":
                self.wandb = start_wandb(cfg, run_dir)
        self.bar = bar(total=total_steps, initial=start_step, desc=f"{objective} pre-training",
                       progress=progress and dist_info.is_main)
        self.reset()

    def reset(self) -> None:
        self.running: dict[str, float] = {}
        self.steps, self.samples, self.tick = 0, 0, time.perf_counter()

    def update(self, out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], accum: int) -> None:
        """One micro-batch: its metrics (a 1/accum share of the step's) and its replaced samples."""
        for key, value in out.items():
            self.running[key] = self.running.get(key, 0.0) + float(value.detach()) / accum
        if "replaced" in batch:  # samples whose files broke at read time (counted, replaced deterministically)
            self.running["replaced_samples"] = self.running.get("replaced_samples", 0.0) + float((batch["replaced"] > 0).sum())
        self.samples += next(iter(batch.values())).shape[0] * self.dist_info.world_size

    def log(self, step: int, epoch: int, lr: float) -> None:
        """Write the means since the last log (over all processes) as one record."""
        running = self.running
        if self.dist_info.world_size > 1:  # the global-batch means
            values = torch.tensor(list(running.values()), dtype=torch.float64)
            dist.all_reduce(values)
            running = {k: v if k == "replaced_samples" else v / self.dist_info.world_size for k, v in zip(running, values.tolist())}
        elapsed = time.perf_counter() - self.tick
        record = {"step": step, "epoch": epoch, "lr": lr,
                  **{k: v if k == "replaced_samples" else v / self.steps for k, v in running.items()},
                  "samples_per_s": self.samples / max(elapsed, 1e-9), "time": time.time(), "precision": self.precision}
        if self.dist_info.is_main:
            append_jsonl(self.path, record)
            scalars = {f"train/{k}": v for k, v in record.items() if k not in ("step", "time", "epoch", "precision")}
            for key, value in scalars.items():
                self.writer.add_scalar(key, value, step)
            if self.wandb is not None:
                self.wandb.log(scalars, step=step)
            self.bar.set_postfix(loss=f"{record['loss']:.4f}", lr=f"{lr:.2e}")
            if self.bar.disable:  # no bar (--no-progress, or a log file): a line per log step instead
                log.info("step %d/%d loss %.4f lr %.2e %.1f samples/s", step, self.bar.total, record["loss"], lr,
                         record["samples_per_s"])
        self.reset()

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """An (H, W, 3) uint8 image to TensorBoard (and W&B)."""
        self.writer.add_image(tag, image, step, dataformats="HWC")
        if self.wandb is not None:
            import wandb

            self.wandb.log({tag: wandb.Image(image)}, step=step)

    def close(self) -> None:
        self.bar.close()
        if self.writer is not None:
            self.writer.close()
        if self.wandb is not None:
            self.wandb.finish()


def start_wandb(cfg: TrainConfig, run_dir: Path) -> Any:
    """A W&B run beside TensorBoard, files under run_dir/wandb; offline mode needs no network (`wandb sync` later).
    Resumed runs continue the same W&B run (its id is the run folder's name and a hash of its path)."""
    try:
        import wandb
    except ImportError:
        raise ConfigError("wandb=offline/online needs the wandb package: pip install 'stp-toolkit[wandb]'") from None
    import hashlib

    run_id = f"{run_dir.name}-{hashlib.sha1(str(run_dir.resolve()).encode()).hexdigest()[:8]}"
    return wandb.init(project=cfg.wandb_project, name=run_dir.name, id=run_id, resume="allow", dir=str(run_dir),
                      mode=cfg.wandb, config=to_dict(cfg))


@dataclass
class Loop:
    """The training loop's state and parts, built once by `train`."""

    model: nn.Module
    ddp_model: nn.Module  # the model, or its DistributedDataParallel wrapper
    loader: torch.utils.data.DataLoader
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    schedule: Schedule
    progress: Progress
    cfg: TrainConfig
    dist_info: Distributed
    device: torch.device
    metrics: MetricLogger
    precision: str = "fp32"


def train_one_epoch(loop: Loop, end_of_step: Callable[[dict[str, torch.Tensor], float], None]) -> None:
    """One pass over the loader from `loop.progress` (an epoch, or what is left of it), stopping at the last step.

    Per micro-batch: masking noise, lr, forward under autocast, loss / accum backward; every `accum`
    micro-batches an optimizer step (`optimizer_step`), then `end_of_step(batch, lr)` (logging, previews, checkpoints).
    """
    progress, schedule = loop.progress, loop.schedule
    micro = 0
    for batch in loop.loader:
        batch = {k: v.to(loop.device, non_blocking=True) for k, v in batch.items() if isinstance(v, torch.Tensor)}
        lr = forward_backward(loop, batch, micro)
        micro += 1
        progress.batch_in_epoch += 1
        if micro < schedule.accum:
            continue
        micro = 0
        optimizer_step(loop)
        if progress.batch_in_epoch == loop.loader.sampler.batches_per_epoch:
            progress.epoch, progress.batch_in_epoch = progress.epoch + 1, 0  # the loader's iterator ends here too
        end_of_step(batch, lr)
        if progress.step >= schedule.total_steps:
            return


def forward_backward(loop: Loop, batch: dict[str, torch.Tensor], micro: int) -> float:
    """One micro-batch: masking noise, the step's lr, forward under autocast, backward of loss / accum; its lr."""
    model, cfg, dist_info, progress = loop.model, loop.cfg, loop.dist_info, loop.progress
    if isinstance(model, Masked):
        shape = (cfg.batch_size * dist_info.world_size, batch["frames"].shape[1], model.num_patches)
        batch["mask_noise"] = mask_noise(cfg.seed, progress.step, micro, shape, dist_info.rank, cfg.batch_size).to(loop.device)
    if isinstance(model, StepAware):
        model.set_step(progress.step)
    lr = loop.schedule.lr(progress.step)
    for group in loop.optimizer.param_groups:
        group["lr"] = lr
    last = micro + 1 == loop.schedule.accum
    sync = loop.ddp_model.no_sync() if dist_info.world_size > 1 and not last else contextlib.nullcontext()
    with sync:
        with autocast(loop.precision, loop.device):
            out = loop.ddp_model(batch)
        loss = out["loss"]
        if not torch.isfinite(loss):
            raise FloatingPointError(f"loss is {loss.item()} at step {progress.step}; stopping (lower the lr?)")
        loop.scaler.scale(loss / loop.schedule.accum).backward()
    loop.metrics.update(out, batch, loop.schedule.accum)
    return lr


def optimizer_step(loop: Loop) -> None:
    """Clip, step, zero the gradients, count the step; then the model's post-step hook (PostStep)."""
    if loop.cfg.optim.clip_grad is not None:
        loop.scaler.unscale_(loop.optimizer)
        nn.utils.clip_grad_norm_(loop.model.parameters(), loop.cfg.optim.clip_grad)
    loop.scaler.step(loop.optimizer)
    loop.scaler.update()
    loop.optimizer.zero_grad(set_to_none=True)
    loop.progress.step += 1
    loop.metrics.steps += 1
    loop.metrics.bar.update(1)
    if isinstance(loop.model, PostStep):
        loop.model.after_optimizer_step(loop.progress.step)


def train(
    model: nn.Module,
    dataset: torch.utils.data.Dataset,
    cfg: TrainConfig,
    resume: bool = False,
    checkpoint_extra: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Train `model` on `dataset` as configured; returns the final checkpoint folder.

    A run folder that has checkpoints is continued only with `resume`, replaced only with `overwrite`
    (check_run_folder). The checkpoints record the model's registered objective (stp.models.objective_of)."""
    loop, run_dir = build_loop(model, dataset, cfg, resume, overwrite)
    progress, schedule, dist_info = loop.progress, loop.schedule, loop.dist_info
    objective = objective_of(model)
    norm = (tuple(cfg.data.mean), tuple(cfg.data.std))
    last_checkpoint: Path | None = None

    def write_checkpoint() -> Path:
        extra = {**(checkpoint_extra or {}), "precision": loop.precision}
        return save_training_checkpoint(run_dir, model, loop.optimizer, loop.scaler, progress, cfg, dist_info, objective, norm, extra)

    def end_of_step(batch: dict[str, torch.Tensor], lr: float) -> None:
        nonlocal last_checkpoint
        step, last = progress.step, progress.step == schedule.total_steps
        if step % cfg.log_every == 0 or last:
            loop.metrics.log(step, progress.epoch, lr)
        if dist_info.is_main and isinstance(model, Previewing) and (step % cfg.preview_every == 0 or last):
            model.eval()
            image = save_preview(model.preview({k: v[:4] for k, v in batch.items()}), *norm, run_dir / "previews" / f"step_{step:08d}.png")
            loop.metrics.image("previews/reconstruction", image, step)
            model.train()
        if step % cfg.checkpoint_every == 0 or last:
            last_checkpoint = write_checkpoint()

    model.train()
    while progress.step < schedule.total_steps:
        loop.loader.sampler.set_position(progress.epoch, progress.batch_in_epoch)
        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(progress.epoch)
        train_one_epoch(loop, end_of_step)
    loop.metrics.close()
    close_logging()
    if last_checkpoint is None:
        last_checkpoint = write_checkpoint()
    if dist_info.is_main:
        log.info("finished at step %d; checkpoint %s", progress.step, last_checkpoint)
    return last_checkpoint


def log_plan(schedule: Schedule, cfg: TrainConfig, dist_info: Distributed, objective: str, precision: str,
             device: torch.device) -> None:
    """The run's plan in the log; a warning when the warm-up was clipped to the run."""
    if schedule.requested_warmup > schedule.total_steps:
        log.warning("the warm-up (%d steps) is longer than the run (%d steps): clipped, so the lr ramps up to its peak "
                    "%.3g over the whole run and never decays (set optim.warmup_steps below max_steps)",
                    schedule.requested_warmup, schedule.total_steps, schedule.peak_lr)
    log.info(
        "training %s: %d steps (%d per epoch), effective batch %d (%d x %d processes x %d accumulation), "
        "peak lr %.3g, warm-up %d steps, amp %s, device %s",
        objective, schedule.total_steps, schedule.steps_per_epoch, schedule.effective_batch, cfg.batch_size,
        dist_info.world_size, schedule.accum, schedule.peak_lr, schedule.warmup, precision, device,
    )


def build_loop(model: nn.Module, dataset: torch.utils.data.Dataset, cfg: TrainConfig, resume: bool,
               overwrite: bool = False) -> tuple[Loop, Path]:
    """Processes, run folder, seeds, schedule, sampler, optimizer, precision, the resumed position, loader, logger."""
    dist_info, device = init_distributed()
    run_dir = Path(cfg.run_dir)
    if dist_info.is_main:
        check_run_folder(cfg, resume, overwrite)
        writable_folder(run_dir, "run folder")
        save_config(cfg, run_dir / "config.yaml")
    setup_logging(run_dir, dist_info.is_main)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    torch.manual_seed(cfg.seed + dist_info.rank)

    schedule = make_schedule(cfg, len(dataset), dist_info.world_size)
    sampler = GlobalBatchSampler(len(dataset), cfg.batch_size, cfg.seed, dist_info.rank, dist_info.world_size, schedule.accum)
    model.to(device)
    optimizer = torch.optim.AdamW(param_groups(model, cfg.optim.weight_decay), lr=schedule.peak_lr, betas=cfg.optim.betas)
    precision = resolve_precision(cfg.amp, device)  # recorded in metrics.jsonl and the checkpoints
    scaler = torch.amp.GradScaler(device.type, enabled=DTYPES[precision] == torch.float16)
    objective = objective_of(model)
    progress = Progress()
    if resume:
        progress = resume_from(run_dir, model, optimizer, scaler, dist_info) or progress

    ddp_model = model
    if dist_info.world_size > 1:
        ddp_model = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    loader = make_loader(dataset, cfg.batch_size, sampler=sampler, num_workers=cfg.data.num_workers)
    loader.generator = torch.Generator().manual_seed(cfg.seed)  # keep the global RNG out of the loader
    if dist_info.is_main:
        log_plan(schedule, cfg, dist_info, objective, precision, device)
    metrics = MetricLogger(run_dir, dist_info, schedule.total_steps, progress.step, objective, precision, cfg.progress, cfg)
    return Loop(model, ddp_model, loader, optimizer, scaler, schedule, progress, cfg, dist_info, device, metrics, precision), run_dir


# --------------------------------------------------------------------------------------------
# Checkpoints of a run (the model in stp.checkpoint format + training_state.pt)
# --------------------------------------------------------------------------------------------
def save_training_checkpoint(run_dir, model, optimizer, scaler, progress, cfg, dist_info, objective, norm, extra) -> Path:
    """checkpoints/step_*: weights, optimizer, scaler, every rank's RNG states, the data position; keeps the last K."""
    rngs = [rng_state()]
    if dist_info.world_size > 1:
        gathered: list[Any] = [None] * dist_info.world_size
        dist.all_gather_object(gathered, rngs[0])
        rngs = gathered
    path = run_dir / "checkpoints" / f"step_{progress.step:08d}"
    if dist_info.is_main:
        training_state = {
            "optimizer": optimizer.state_dict(), "scaler": scaler.state_dict(), "rng": rngs,
            "step": progress.step, "epoch": progress.epoch, "batch_in_epoch": progress.batch_in_epoch, "config": to_dict(cfg),
        }
        save_checkpoint(path, model, objective=objective, step=progress.step, image_size=cfg.data.image_size,
                        mean=norm[0], std=norm[1], extra=extra, training_state=training_state)
        older = [f for f in sorted((run_dir / "checkpoints").glob("step_*")) if f.name < path.name]
        for folder in older[: max(0, len(older) - (cfg.keep_last - 1))]:  # never the one just written
            shutil.rmtree(folder, ignore_errors=True)
    if dist_info.world_size > 1:
        dist.barrier()
    return path


def resume_from(run_dir: Path, model, optimizer, scaler, dist_info: Distributed) -> Progress | None:
    """Restore the last readable checkpoint of the run folder (weights, optimizer, scaler, RNG, position);
    a damaged one (truncated, checksum mismatch, not tensors) is skipped with a warning for the one before.
    None if there is none."""
    candidates = checkpoints_of(run_dir)
    if not candidates:
        log.info("--resume: no checkpoint in %s, starting from scratch", run_dir / "checkpoints")
        return None
    problems = []
    for checkpoint in reversed(candidates):
        try:
            state, _ = read_checkpoint(checkpoint)
            training_state = load_training_state(checkpoint)
            break
        except CheckpointError as error:
            problems.append(str(error))
            message = f"warning: cannot resume from {checkpoint.name} ({error}); trying the checkpoint before it"
            log.warning(message)
            if dist_info.is_main:
                print(message, file=sys.stderr)
    else:
        raise CheckpointError(f"--resume: no checkpoint of {run_dir} is readable: " + "; ".join(problems))
    model.load_state_dict(state)
    optimizer.load_state_dict(training_state["optimizer"])
    scaler.load_state_dict(training_state["scaler"])
    set_rng_state(training_state["rng"][dist_info.rank] if dist_info.world_size > 1 else training_state["rng"][0])
    progress = Progress(training_state["step"], training_state["epoch"], training_state["batch_in_epoch"])
    log.info("resumed from %s at step %d (epoch %d, batch %d)", checkpoint, progress.step, progress.epoch, progress.batch_in_epoch)
    return progress
