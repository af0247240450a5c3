"""The MaskViT pipeline's run configuration (`configs/maskvit/*.yaml`), validated at load for every stage.

`MaskViTRunConfig.validate` checks what each stage will need before any of them runs: videos ->
tokenizer -> transformer -> predict -> plan (e.g. that the planning horizon fills the model's
clip), so that a profile cannot fail hours in.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from maskvit.decode import SCHEDULES
from maskvit.metrics import LPIPS_NETS
from maskvit.model import MaskViTConfig
from maskvit.sim import VideoConfig
from maskvit.tokenizer import TokenizerConfig
from stp.data import DataConfig
from stp.train import TrainConfig


@dataclass
class DecodeConfig:
    steps: int = 12
    schedule: str = "cosine"
    temperature: float = 4.5
    top_p: float = 1.0


@dataclass
class PlanConfig:
    """CEM visual MPC (MaskViT Table 6 values in gpu.yaml)."""

    horizon: int = 10
    samples: int = 256
    iterations: int = 3
    elite_fraction: float = 0.05
    beta: float = 0.3  # noise correlation across time
    last_step_weight: float = 10.0
    replan_every: int = 3
    decode_steps: int = 5
    schedule: str = "cosine"  # Table 6
    temperature: float = 0.0  # Gumbel noise on confidences while planning (Table 5 gives the planning model's RoboNet setting none)
    # How a planning prediction picks token ids: "argmax" (with temperature 0 the prediction is
    # deterministic, so CEM ranks actions, not sampling noise) or "sample" (ids drawn at temperature
    # 1; the cost is the mean over `cost_draws` predictions). Recorded with every episode.
    prediction: str = "argmax"
    cost_draws: int = 1
    goal_tolerance: float = 0.01  # the goal image's tool centre is within this of the target (success: 0.05 m)
    episode_steps: int = 15  # control steps per episode
    episodes: int = 5
    seed: int = 1000  # episode seeds seed, seed + 1, ...
    init_std: float = 1.0  # initial action std (actions are in [-1, 1])
    policies: list[str] = field(default_factory=lambda: ["maskvit_cem", "oracle_tokenizer_cem", "oracle_cem", "random"])  # maskvit.plan.POLICIES
    execute: str = "best"  # "best": the last CEM iteration's best sample (paper, A.2); "mean": the elites' mean
    warm_start: bool = False  # start each replan from the previous plan shifted by replan_every (paper: no)

    def validate(self) -> None:
        from maskvit.plan import POLICIES

        if self.execute not in ("best", "mean"):
            raise ValueError(f"plan.execute must be 'best' or 'mean', got {self.execute!r}")
        if self.prediction not in ("argmax", "sample"):
            raise ValueError(f"plan.prediction must be 'argmax' or 'sample', got {self.prediction!r}")
        if self.cost_draws < 1 or (self.prediction == "argmax" and self.cost_draws != 1):
            raise ValueError(f"plan.cost_draws must be >= 1 (and 1 with prediction: argmax, which is deterministic), got {self.cost_draws}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"plan.schedule must be one of {sorted(SCHEDULES)}, got {self.schedule!r}")
        unknown = sorted(set(self.policies) - set(POLICIES))
        if unknown:
            raise ValueError(f"plan.policies: unknown {unknown}; expected a subset of {list(POLICIES)}")
        if not 0 < self.goal_tolerance < 0.05:
            raise ValueError(f"plan.goal_tolerance must be in (0, 0.05) m (inside the success region), got {self.goal_tolerance}")
        if not 1 <= self.replan_every <= self.horizon:
            raise ValueError(f"plan.replan_every must be in [1, horizon={self.horizon}], got {self.replan_every}")
        if self.samples < 1 or self.iterations < 1 or not 0 < self.elite_fraction <= 1:
            raise ValueError(f"plan: samples and iterations must be >= 1 and elite_fraction in (0, 1], got "
                             f"{self.samples}, {self.iterations}, {self.elite_fraction}")


@dataclass
class MetricsConfig:
    """Weight files for LPIPS / FVD in `predict` (nothing is downloaded); unset -> "not computed"."""

    lpips_weights: str | None = None  # torchvision backbone state dict, e.g. alexnet-owt-7be5be79.pth
    lpips_net: str = "alex"  # alex | vgg | squeeze (the lpips package's bundled linear layers)
    i3d_weights: str | None = None  # the I3D TorchScript file i3d_torchscript.pt

    def validate(self) -> None:
        if self.lpips_net not in LPIPS_NETS:
            raise ValueError(f"metrics.lpips_net must be one of {sorted(LPIPS_NETS)}, got {self.lpips_net!r}")


@dataclass
class MaskViTRunConfig:
    KEY_ALIASES: ClassVar[dict[str, str]] = {"out": "run_dir"}  # `out` is every command's output key

    run_dir: str = "runs/maskvit_cpu"  # every stage's output folder (alias: out)
    frames_from: str = "videos"  # "videos" (random-action sim videos) or "data" (stp.data sources)
    videos: VideoConfig = field(default_factory=VideoConfig)
    held_out_episodes: int = 8  # evaluation videos, seeds after the training ones
    data: DataConfig | None = None  # frames_from: data -> training clips (e.g. LeRobot demos with with_actions)
    heldout_data: DataConfig | None = None  # frames_from: data -> held-out clips for predict
    tokenizer: TokenizerConfig = field(default_factory=TokenizerConfig)
    tokenizer_train: TrainConfig = field(default_factory=TrainConfig)  # the tokenizer's loop (settings in gpu.yaml)
    model: MaskViTConfig = field(default_factory=MaskViTConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    threads: int = 1  # intra-op threads (on a shared 2-core machine one thread is fastest)
    progress: bool = True  # progress bars (never when the output is not a terminal); --no-progress

    def validate(self) -> None:
        if self.frames_from not in ("videos", "data"):
            raise ValueError(f"frames_from must be 'videos' or 'data', got {self.frames_from!r}")
        if self.frames_from == "data" and self.data is None:
            raise ValueError("frames_from: data needs a data: block (stp.data DataConfig)")
        if self.tokenizer.image_size != self.videos.image_size and self.frames_from == "videos":
            raise ValueError(f"tokenizer.image_size {self.tokenizer.image_size} != videos.image_size {self.videos.image_size}")
        if self.model.codebook_size != self.tokenizer.codebook_size:
            raise ValueError(f"model.codebook_size {self.model.codebook_size} != tokenizer.codebook_size {self.tokenizer.codebook_size}")
        if self.model.grid != self.tokenizer.grid_size:
            raise ValueError(f"model.grid {self.model.grid} != tokenizer grid {self.tokenizer.grid_size} (image_size / downsampling)")
        if self.model.frames > self.videos.frames and self.frames_from == "videos":
            raise ValueError(f"model.frames {self.model.frames} > videos.frames {self.videos.frames}")
        if self.decode.schedule not in SCHEDULES:
            raise ValueError(f"decode.schedule must be one of {sorted(SCHEDULES)}, got {self.decode.schedule!r}")
        self.videos.validate()
        self.tokenizer.validate()
        self.model.validate()
        self.metrics.validate()
        self.plan.validate()
        # plan (run with an action-conditioned model only): MaskViT predicts the horizon's frames after its context, in one clip
        if self.model.action_dim > 0 and "maskvit_cem" in self.plan.policies:
            if self.plan.horizon != self.model.frames - self.model.context_frames:
                raise ValueError(f"plan.horizon {self.plan.horizon} != model.frames - model.context_frames = "
                                 f"{self.model.frames} - {self.model.context_frames}: MaskViT predicts the horizon in one clip")
            if self.model.goal_conditioned:
                raise ValueError("plan: a goal-conditioned model needs the goal among its context tokens, which maskvit.plan does not provide")
