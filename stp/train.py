"""The one training loop of every objective (MAE, STP, MaskViT), and `stp pretrain` / `stp post-pretrain`.

A model is an `nn.Module` whose `forward(batch)` returns a dict with a scalar "loss" (and other
scalar metrics). The loop gives it `batch["frames"]` (B, T, 3, H, W) from a `ClipDataset` and, for
models with a `num_patches` attribute, `batch["mask_noise"]` (B, T, L): uniform noise drawn from
(seed, step, micro-step) for the whole global batch and sliced per rank, so that masks do not depend
on the number of processes or on where a run was resumed. A model with a `set_step(step)` method
is told the optimizer step (0-based, the one the batch contributes to) before every forward, e.g.
to switch a loss term on at a given step; resumed runs tell it the resumed step.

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

import argparse
import contextlib
import json
import logging
import math
import os
import random
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn
from tqdm import tqdm

from stp.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from stp.config import ConfigError, load_config, save_config, to_dict
from stp.data import DataConfig, SourceConfig, build_dataset, make_loader
from stp.models import create_model
from stp.models.vit import VIT_SIZES
from stp.io import atomic_write
from stp.precision import AMP_CHOICES, DTYPES, autocast, resolve_precision

log = logging.getLogger("stp.train")


# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------
@dataclass
class ModelConfig:
    name: str = "stp_vit_tiny_patch16"  # see stp.models; the image size comes from data.image_size
    kwargs: dict[str, Any] = field(default_factory=dict)  # constructor overrides (mask ratios, decoder size, ...)


@dataclass
class OptimConfig:
    base_lr: float = 1.5e-4  # lr = base_lr * effective_batch_size / 256
    lr: float | None = None  # absolute peak lr (overrides base_lr)
    min_lr: float = 0.0
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    warmup_epochs: float = 5.0
    warmup_steps: int | None = None  # overrides warmup_epochs
    clip_grad: float | None = None


@dataclass
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    batch_size: int = 64  # per process and micro-step
    effective_batch_size: int | None = None  # if set, accumulation = effective / (batch_size * world size)
    accum_iter: int = 1
    epochs: float = 1.0
    max_steps: int | None = None  # optimizer steps; overrides epochs
    amp: str = "auto"  # auto (bf16 on CUDA and on CPUs with AMX / AVX512-BF16, else fp32) | bf16 | fp16 | none
    seed: int = 0
    run_dir: str = "runs/pretrain"
    init_from: str | None = None  # start from a checkpoint (post-pre-training)
    checkpoint_every: int = 500
    keep_last: int = 2
    log_every: int = 10
    preview_every: int = 500
    deterministic: bool = False
    threads: int | None = None  # intra-op threads of the main process (default: torch's)

    def validate(self) -> None:
        if self.amp not in AMP_CHOICES:
            raise ValueError(f"amp must be auto, bf16, fp16 or none, got {self.amp!r}")
        for key in ("batch_size", "accum_iter", "checkpoint_every", "keep_last", "log_every", "preview_every"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
        if self.max_steps is None and self.epochs <= 0:
            raise ValueError("give epochs > 0 or max_steps")
        self.data.validate(require_sources=False)  # sources may come from the command line or the default corpus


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
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def latest_checkpoint(run_dir: Path) -> Path | None:
    folders = sorted((run_dir / "checkpoints").glob("step_*"))
    folders = [f for f in folders if (f / "training_state.pt").is_file()]
    return folders[-1] if folders else None


def setup_logging(run_dir: Path, is_main: bool) -> None:
    if not is_main:
        return
    handler = logging.FileHandler(run_dir / "train.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    if not any(isinstance(h, logging.FileHandler) and h.baseFilename == handler.baseFilename for h in root.handlers):
        root.addHandler(handler)
    root.setLevel(logging.INFO)


def save_preview(rows: list[dict[str, torch.Tensor]], mean: tuple, std: tuple, path: Path, max_samples: int = 4) -> None:
    """A PNG grid: per sample and frame (current / future), input | masked | prediction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean_t = torch.tensor(mean).view(1, 3, 1, 1)
    std_t = torch.tensor(std).view(1, 3, 1, 1)
    samples = min(max_samples, rows[0]["input"].shape[0])
    columns = ["input", "masked", "prediction"]
    fig, axes = plt.subplots(samples * len(rows), 3, figsize=(6, 2 * samples * len(rows)), squeeze=False)
    for s in range(samples):
        for r, row in enumerate(rows):
            for c, column in enumerate(columns):
                image = (row[column][s : s + 1].float().cpu() * std_t + mean_t).clamp(0, 1)[0].permute(1, 2, 0).numpy()
                ax = axes[s * len(rows) + r, c]
                ax.imshow(image)
                ax.set_xticks([])
                ax.set_yticks([])
                if c == 0:
                    ax.set_ylabel(row["label"], fontsize=8)
                if s == 0 and r == 0:
                    ax.set_title(column, fontsize=9)
    fig.tight_layout()
    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------
def train(
    model: nn.Module,
    dataset: torch.utils.data.Dataset,
    cfg: TrainConfig,
    resume: bool = False,
    objective: str | None = None,
    checkpoint_extra: dict[str, Any] | None = None,
) -> Path:
    """Train `model` on `dataset` as configured; returns the final checkpoint folder."""
    dist_info, device = init_distributed()
    run_dir = Path(cfg.run_dir)
    if dist_info.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, run_dir / "config.yaml")
    setup_logging(run_dir, dist_info.is_main)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    torch.manual_seed(cfg.seed + dist_info.rank)

    accum = cfg.accum_iter
    if cfg.effective_batch_size is not None:
        per_step = cfg.batch_size * dist_info.world_size
        if cfg.effective_batch_size % per_step:
            raise ConfigError(
                f"effective_batch_size {cfg.effective_batch_size} is not a multiple of batch_size x processes = {per_step}"
            )
        accum = cfg.effective_batch_size // per_step
    effective_batch = cfg.batch_size * dist_info.world_size * accum
    sampler = GlobalBatchSampler(len(dataset), cfg.batch_size, cfg.seed, dist_info.rank, dist_info.world_size, accum)
    if sampler.batches_per_epoch < accum:
        raise ConfigError(
            f"the dataset has {len(dataset)} samples per epoch: fewer than one effective batch of {effective_batch}"
        )
    steps_per_epoch = sampler.batches_per_epoch // accum
    total_steps = cfg.max_steps or max(1, int(round(cfg.epochs * steps_per_epoch)))
    warmup = cfg.optim.warmup_steps if cfg.optim.warmup_steps is not None else int(cfg.optim.warmup_epochs * steps_per_epoch)
    warmup = min(warmup, total_steps)
    peak_lr = cfg.optim.lr if cfg.optim.lr is not None else cfg.optim.base_lr * effective_batch / 256

    model.to(device)
    optimizer = torch.optim.AdamW(param_groups(model, cfg.optim.weight_decay), lr=peak_lr, betas=cfg.optim.betas)
    precision = resolve_precision(cfg.amp, device)  # [speed] recorded in metrics.jsonl and the checkpoints
    amp_dtype = DTYPES[precision]
    scaler = torch.amp.GradScaler(device.type, enabled=amp_dtype == torch.float16)
    objective = objective or getattr(model, "objective", "model")
    norm = (tuple(cfg.data.mean), tuple(cfg.data.std))

    step, epoch, batch_in_epoch = 0, 0, 0
    if resume:
        checkpoint = latest_checkpoint(run_dir)
        if checkpoint is None:
            log.info("--resume: no checkpoint in %s, starting from scratch", run_dir / "checkpoints")
        else:
            state, _ = read_checkpoint(checkpoint)
            model.load_state_dict(state)
            training_state = torch.load(checkpoint / "training_state.pt", map_location="cpu", weights_only=False)
            optimizer.load_state_dict(training_state["optimizer"])
            scaler.load_state_dict(training_state["scaler"])
            set_rng_state(training_state["rng"][dist_info.rank] if dist_info.world_size > 1 else training_state["rng"][0])
            step, epoch, batch_in_epoch = training_state["step"], training_state["epoch"], training_state["batch_in_epoch"]
            log.info("resumed from %s at step %d (epoch %d, batch %d)", checkpoint, step, epoch, batch_in_epoch)

    ddp_model = model
    if dist_info.world_size > 1:
        ddp_model = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    loader = make_loader(dataset, cfg.batch_size, sampler=sampler, num_workers=cfg.data.num_workers)
    loader.generator = torch.Generator().manual_seed(cfg.seed)  # keep the global RNG out of the loader
    writer = None
    if dist_info.is_main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tb"))
        log.info(
            "training %s: %d steps (%d per epoch), effective batch %d (%d x %d processes x %d accumulation), "
            "peak lr %.3g, warm-up %d steps, amp %s, device %s",
            objective, total_steps, steps_per_epoch, effective_batch, cfg.batch_size, dist_info.world_size, accum,
            peak_lr, warmup, precision, device,
        )
    bar = tqdm(total=total_steps, initial=step, desc=f"{objective} pre-training", disable=not dist_info.is_main, dynamic_ncols=True)
    metrics_path = run_dir / "metrics.jsonl"
    running: dict[str, float] = {}
    tick, samples_since, steps_since = time.perf_counter(), 0, 0
    last_checkpoint: Path | None = None

    def write_checkpoint() -> Path:
        rngs = [rng_state()]
        if dist_info.world_size > 1:
            gathered: list[Any] = [None] * dist_info.world_size
            dist.all_gather_object(gathered, rngs[0])
            rngs = gathered
        path = run_dir / "checkpoints" / f"step_{step:08d}"
        if dist_info.is_main:
            training_state = {
                "optimizer": optimizer.state_dict(), "scaler": scaler.state_dict(), "rng": rngs,
                "step": step, "epoch": epoch, "batch_in_epoch": batch_in_epoch, "config": to_dict(cfg),
            }
            save_checkpoint(path, model, objective=objective, step=step, image_size=cfg.data.image_size,
                            mean=norm[0], std=norm[1], extra={**(checkpoint_extra or {}), "precision": precision}, training_state=training_state)
            old = sorted((run_dir / "checkpoints").glob("step_*"))[: -cfg.keep_last]
            for folder in old:
                shutil.rmtree(folder, ignore_errors=True)
        if dist_info.world_size > 1:
            dist.barrier()
        return path

    model.train()
    while step < total_steps:
        sampler.set_position(epoch, batch_in_epoch)
        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(epoch)
        micro = 0
        for batch in loader:
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items() if isinstance(v, torch.Tensor)}
            if hasattr(model, "num_patches"):
                shape = (cfg.batch_size * dist_info.world_size, batch["frames"].shape[1], model.num_patches)
                batch["mask_noise"] = mask_noise(cfg.seed, step, micro, shape, dist_info.rank, cfg.batch_size).to(device)
            if hasattr(model, "set_step"):
                model.set_step(step)
            lr = learning_rate(step, peak_lr, cfg.optim.min_lr, warmup, total_steps)
            for group in optimizer.param_groups:
                group["lr"] = lr
            micro += 1
            sync = ddp_model.no_sync() if dist_info.world_size > 1 and micro < accum else contextlib.nullcontext()
            with sync:
                with autocast(precision, device):
                    out = ddp_model(batch)
                loss = out["loss"]
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"loss is {loss.item()} at step {step}; stopping (lower the lr?)")
                scaler.scale(loss / accum).backward()
            for key, value in out.items():
                running[key] = running.get(key, 0.0) + float(value.detach()) / accum
            if "replaced" in batch:  # samples whose files broke at read time (counted, replaced deterministically)
                running["replaced_samples"] = running.get("replaced_samples", 0.0) + float((batch["replaced"] > 0).sum())
            batch_in_epoch += 1
            samples_since += next(iter(batch.values())).shape[0] * dist_info.world_size
            if micro < accum:
                continue
            micro = 0
            if cfg.optim.clip_grad is not None:
                scaler.unscale_(optimizer)
                nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.clip_grad)
            scaler.step(optimizer)
            scaler.update()
            optimizer.zero_grad(set_to_none=True)
            step += 1
            steps_since += 1
            bar.update(1)
            if batch_in_epoch == sampler.batches_per_epoch:
                epoch, batch_in_epoch = epoch + 1, 0  # the loader's iterator ends here too
            if step % cfg.log_every == 0 or step == total_steps:
                if dist_info.world_size > 1:  # log the global-batch means
                    values = torch.tensor(list(running.values()), dtype=torch.float64)
                    dist.all_reduce(values)
                    running = {k: v if k == "replaced_samples" else v / dist_info.world_size
                               for k, v in zip(running, values.tolist())}
                elapsed = time.perf_counter() - tick
                record = {"step": step, "epoch": epoch, "lr": lr,
                          **{k: v if k == "replaced_samples" else v / steps_since for k, v in running.items()},
                          "samples_per_s": samples_since / max(elapsed, 1e-9), "time": time.time(), "precision": precision}
                if dist_info.is_main:
                    with metrics_path.open("a") as handle:
                        handle.write(json.dumps(record) + "\n")
                    for key, value in record.items():
                        if key not in ("step", "time", "epoch", "precision"):
                            writer.add_scalar(f"train/{key}", value, step)
                    bar.set_postfix(loss=f"{record['loss']:.4f}", lr=f"{lr:.2e}")
                running, steps_since, samples_since, tick = {}, 0, 0, time.perf_counter()
            if dist_info.is_main and hasattr(model, "preview") and (step % cfg.preview_every == 0 or step == total_steps):
                model.eval()
                save_preview(model.preview({k: v[:4] for k, v in batch.items()}), *norm,
                             run_dir / "previews" / f"step_{step:08d}.png")
                model.train()
            if step % cfg.checkpoint_every == 0 or step == total_steps:
                last_checkpoint = write_checkpoint()
            if step >= total_steps:
                break
    bar.close()
    if writer is not None:
        writer.close()
    if last_checkpoint is None:
        last_checkpoint = write_checkpoint()
    if dist_info.is_main:
        log.info("finished at step %d; checkpoint %s", step, last_checkpoint)
    return last_checkpoint


# --------------------------------------------------------------------------------------------
# Building models and data from configs
# --------------------------------------------------------------------------------------------
def build_model(cfg: TrainConfig) -> nn.Module:
    kwargs = dict(cfg.model.kwargs)
    kwargs.setdefault("img_size", cfg.data.image_size)
    try:
        return create_model(cfg.model.name, **kwargs)
    except (ValueError, TypeError) as error:
        raise ConfigError(f"model: {error}") from None


def init_model_from(path: str, cfg: TrainConfig) -> tuple[nn.Module, list[str]]:
    """A model of `cfg.model.name`'s objective initialised from any checkpoint load_encoder accepts.

    Tensors present in the checkpoint with matching shapes are loaded (the released STP `.pth` brings
    its decoders too); the rest stay freshly initialised and are reported. The encoder architecture
    (width, depth, patch) is taken from the checkpoint.
    """
    from stp.checkpoint import infer_vit_arguments

    state, config = read_checkpoint(path)
    objective = cfg.model.name.split("_vit_")[0] if "_vit_" in cfg.model.name else "vit"
    arguments = infer_vit_arguments(state, path)
    size = next((name for name, (width, _, _) in VIT_SIZES.items() if width == arguments["embed_dim"]), None)
    if size is None:
        raise CheckpointError(f"{path}: encoder width {arguments['embed_dim']} is not a standard ViT width")
    name = f"{objective}_vit_{size}_patch{arguments['patch_size']}"
    kwargs = dict(cfg.model.kwargs)
    if config is not None and config["model_name"] == name:
        kwargs = {**config["model_kwargs"], **kwargs}
    kwargs.update(depth=arguments["depth"], num_heads=arguments["num_heads"], mlp_ratio=arguments["mlp_ratio"])
    # The checkpoint's decoders win over the config's sizes, so that they load (the released STP: 512 / 8 / 16).
    decoder_embed = state.get("decoder_embed_2.weight", state.get("decoder_embed.weight"))
    if decoder_embed is not None and objective != "vit":
        dim = int(decoder_embed.shape[0])
        if kwargs.get("decoder_embed_dim") not in (None, dim):
            log.info("init_from: decoder width %d from the checkpoint (config said %s)", dim, kwargs["decoder_embed_dim"])
        kwargs["decoder_embed_dim"] = dim
        if dim % kwargs.get("decoder_num_heads", 16):
            kwargs["decoder_num_heads"] = 16 if dim % 16 == 0 else 8
        depth_of = lambda prefix: 1 + max((int(k.split(".")[1]) for k in state if k.startswith(prefix)), default=-1)
        spatial, temporal, mae = depth_of("decoder_blocks_1."), depth_of("decoder_blocks_2."), depth_of("decoder_blocks.")
        if objective == "stp" and temporal:
            kwargs["decoder_depth"] = spatial or temporal
            if spatial and temporal != spatial:
                kwargs["temporal_decoder_depth"] = temporal
        elif objective == "mae" and mae:
            kwargs["decoder_depth"] = mae
    kwargs["img_size"] = cfg.data.image_size
    model = create_model(name, **kwargs)
    own = model.state_dict()
    if arguments["img_size"] != cfg.data.image_size:
        from stp.checkpoint import resample_pos_embed

        state = dict(state)
        state["pos_embed"] = resample_pos_embed(state["pos_embed"], model.grid_size)
        state.pop("decoder_pos_embed", None)  # fixed sin-cos: the new model already has it for its grid
    loadable = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(loadable, strict=False)
    fresh = sorted({k.split(".")[0] for k in own if k not in loadable and own[k].requires_grad})
    return model, fresh


def default_sources() -> list[SourceConfig]:
    """The embedded default corpus (MetaWorld videos of non-evaluation tasks), built on first use."""
    from eval.demos import ensure_corpus

    return [SourceConfig(kind="lerobot", path=str(ensure_corpus()))]


def run_training(cfg: TrainConfig, resume: bool = False) -> Path:
    if not cfg.data.sources:
        cfg.data.sources = default_sources()
    dataset = build_dataset(cfg.data, seed=cfg.seed)
    extra: dict[str, Any] = {}
    torch.manual_seed(cfg.seed)  # the same initial weights in every process and every rerun
    if cfg.init_from:
        model, fresh = init_model_from(cfg.init_from, cfg)
        extra["init_from"] = cfg.init_from
        log.info("initialised from %s; freshly initialised: %s", cfg.init_from, fresh or "nothing")
    else:
        model = build_model(cfg)
    return train(model, dataset, cfg, resume=resume, checkpoint_extra=extra)


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------
def _common_arguments(parser: argparse.ArgumentParser, default_config: str | None, config_help: str) -> None:
    parser.add_argument("--config", default=default_config, help=f"config under configs/ or a YAML path ({config_help})")
    parser.add_argument("--data", action="append", default=[], metavar="PATH",
                        help="data source (repeatable): a video folder, a LeRobot dataset root, or MANIFEST.csv@FRAME_ROOT for EgoClip frames")
    parser.add_argument("--run-dir", help="output folder (default from the config)")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint in the run folder")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. optim.base_lr=3e-4 max_steps=100")


def source_from_argument(text: str) -> SourceConfig:
    """`MANIFEST.csv@ROOT` -> EgoClip; a folder with meta/info.json -> LeRobot; else a video folder or file."""
    if "@" in text and text.split("@", 1)[0].endswith(".csv"):
        manifest, root = text.split("@", 1)
        return SourceConfig(kind="egoclip", path=root, manifest=manifest)
    path = Path(text).expanduser()
    if (path / "meta" / "info.json").is_file():
        return SourceConfig(kind="lerobot", path=str(path))
    return SourceConfig(kind="videos", path=str(path))


def _load(args: argparse.Namespace, extra_overrides: list[str]) -> TrainConfig:
    cfg = load_config(TrainConfig, args.config, [*extra_overrides, *args.overrides])
    if args.data:
        cfg.data.sources = [source_from_argument(text) for text in args.data]
    if args.run_dir:
        cfg.run_dir = args.run_dir
    return cfg


def _pretrain(args: argparse.Namespace) -> int:
    cfg = _load(args, [])
    path = run_training(cfg, resume=args.resume)
    print(f"checkpoint: {path}")
    return 0


def _post_pretrain(args: argparse.Namespace) -> int:
    config = args.config or f"post_pretrain/{args.suite}_{args.profile}"
    args.config = config
    cfg = _load(args, [f"init_from={args.init}"])
    if not args.data and not cfg.data.sources:
        raise ConfigError("post-pretrain needs demonstration datasets: --data PATH (LeRobot demos from `stp demos`)")
    path = run_training(cfg, resume=args.resume)
    print(f"checkpoint: {path}")
    return 0


def register_pretrain(parser: argparse.ArgumentParser) -> None:
    _common_arguments(parser, "pretrain/cpu_stp", "default pretrain/cpu_stp")
    parser.set_defaults(func=_pretrain)


def register_post_pretrain(parser: argparse.ArgumentParser) -> None:
    _common_arguments(parser, None, "default post_pretrain/{suite}_{profile}")
    parser.add_argument("--init", required=True, help="checkpoint to start from (any checkpoint load_encoder accepts)")
    parser.add_argument("--suite", default="metaworld", choices=["metaworld", "kitchen", "dmcontrol"])
    parser.add_argument("--profile", default="cpu", choices=["cpu", "gpu"])
    parser.set_defaults(func=_post_pretrain)

