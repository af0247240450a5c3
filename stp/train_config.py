"""The configs of a pre-training run: model, optimiser recipe, data, schedule, run folder (configs/pretrain/)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from stp.data import DataConfig
from stp.precision import AMP_CHOICES


@dataclass
class ModelConfig:
    name: str = "stp_vit_tiny_patch16"  # see stp.models; the image size comes from data.image_size
    kwargs: dict[str, Any] = field(default_factory=dict)  # constructor overrides (mask ratios, decoder size, ...)


@dataclass
class OptimConfig:
    base_lr: float = 1.5e-4  # lr = base_lr * effective_batch_size / 256
    lr: float | None = None  # absolute peak lr (overrides base_lr)
    min_lr: float = 0.0  # floor of the cosine decay
    weight_decay: float = 0.05  # AdamW decay (not on biases, norms, tokens, position embeddings)
    betas: tuple[float, float] = (0.9, 0.95)  # AdamW betas (MAE's)
    warmup_epochs: float = 5.0  # linear warm-up length in epochs
    warmup_steps: int | None = None  # overrides warmup_epochs
    clip_grad: float | None = None  # max gradient norm (None: no clipping)


@dataclass
class LaunchConfig:
    """Where the run executes (stp/launch.py): here, or as a submitit job (MAE's submitit_pretrain.py pattern)."""

    executor: str = "none"  # none: this process (or torchrun's) | local: submitit processes on this machine | slurm
    nodes: int = 1  # SLURM nodes
    gpus_per_node: int = 1  # processes per node, one per GPU (local on a CPU: that many gloo processes)
    partition: str = ""  # SLURM partition (required for slurm)
    time_min: int = 4320  # job time limit, minutes; at the limit (or on preemption) the job requeues and resumes
    cpus_per_task: int = 10  # CPU cores per process (data-loader workers)
    mem_gb: int = 0  # memory per node, GB (0: 40 per GPU, MAE's)
    account: str = ""  # SLURM account (--account), if the cluster needs one
    qos: str = ""  # SLURM quality of service (--qos)
    constraint: str = ""  # SLURM node constraint (--constraint), e.g. volta32gb
    max_requeues: int = 10  # timeouts after which the job is not requeued again (preemptions do not count)
    setup: tuple[str, ...] = ()  # shell lines before the job, e.g. ["source /path/to/.venv/bin/activate"]
    additional_parameters: dict[str, str] = field(default_factory=dict)  # other sbatch options, e.g. {exclude: node12}

    def validate(self) -> None:
        if self.executor not in ("none", "local", "slurm"):
            raise ValueError(f"launch.executor must be none, local or slurm, got {self.executor!r}")
        if self.executor == "slurm" and not self.partition:
            raise ValueError("launch.partition is required with launch.executor=slurm")
        if self.executor == "local" and self.nodes != 1:
            raise ValueError(f"launch.nodes must be 1 with launch.executor=local, got {self.nodes}")
        for key in ("nodes", "gpus_per_node", "time_min", "cpus_per_task"):
            if getattr(self, key) < 1:
                raise ValueError(f"launch.{key} must be >= 1, got {getattr(self, key)}")


@dataclass
class TrainConfig:
    KEY_ALIASES: ClassVar[dict[str, str]] = {"out": "run_dir"}  # `out` is every command's output key

    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    batch_size: int = 64  # per process and micro-step
    effective_batch_size: int | None = None  # if set, accumulation = effective / (batch_size * world size)
    accum_iter: int = 1  # micro-steps per optimizer step (ignored when effective_batch_size is set)
    epochs: float = 1.0  # passes over the data (fractions allowed) unless max_steps is set
    max_steps: int | None = None  # optimizer steps; overrides epochs
    amp: str = "auto"  # auto (bf16 on CUDA and on CPUs with AMX / AVX512-BF16, else fp32) | bf16 | fp16 | none
    seed: int = 0  # initial weights, sampling, masks and augmentation (a rerun is bit-exact)
    run_dir: str = "runs/pretrain"  # the run folder: config, logs, metrics, TensorBoard, previews, checkpoints (alias: out)
    init_from: str | None = None  # start from a checkpoint (post-pre-training)
    checkpoint_every: int = 500  # steps between checkpoints (the last step always writes one)
    keep_last: int = 2  # checkpoints kept in run_dir/checkpoints
    log_every: int = 10  # steps between metrics.jsonl / TensorBoard records
    preview_every: int = 500  # steps between reconstruction previews (previews/*.png, TensorBoard images)
    deterministic: bool = False  # torch deterministic algorithms (slower; warn-only where none exists)
    threads: int | None = None  # intra-op threads of the main process (default: torch's)
    progress: bool = True  # a progress bar (never when the output is not a terminal)
    wandb: str = "off"  # off | offline | online: metrics and previews to Weights & Biases too (extra `wandb`); offline needs no network
    wandb_project: str = "stp"  # the W&B project (the run is named after run_dir)
    launch: LaunchConfig = field(default_factory=LaunchConfig)  # run here, or through submitit (local / SLURM)

    def validate(self) -> None:
        if self.wandb not in ("off", "offline", "online"):
            raise ValueError(f"wandb must be off, offline or online, got {self.wandb!r}")
        if self.amp not in AMP_CHOICES:
            raise ValueError(f"amp must be auto, bf16, fp16 or none, got {self.amp!r}")
        for key in ("batch_size", "accum_iter", "checkpoint_every", "keep_last", "log_every", "preview_every"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.max_steps is None and self.epochs <= 0:
            raise ValueError("give epochs > 0 or max_steps")
        self.data.validate(require_sources=False)  # sources may come from the command line or the default corpus
        self.launch.validate()
