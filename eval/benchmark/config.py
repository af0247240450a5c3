"""The benchmark's typed config (configs/benchmark/*.yaml) and each suite's protocol under it."""

from __future__ import annotations

from dataclasses import dataclass, field

from stp.errors import ConfigError


# The MaskViT trunk's label (stage, run folder, encoder name). eval/ imports nothing of maskvit/ (tests/test_layering.py):
# its stages run the `stp maskvit` command by name and BC loads the checkpoint through the encoder-format registry.
MASKVIT = "maskvit-trunk"
POSITIVE = "state-supervised"  # the supervised positive control's row (Controls.positive: state regression)


@dataclass
class CorpusPart:
    """One simulator's part of the corpus: `stp demos --suite {suite}-corpus`, every episode kept."""

    suite: str  # metaworld | dmcontrol | kitchen
    tasks: list[str]  # TASK:MOTION (eval/suites/motions.py), none an evaluation task
    episodes: int  # per task
    horizon: int  # recorded frames per episode at most
    base_seed: int  # episode seeds base_seed, base_seed + 1, ... (away from every evaluation seed)
    action_noise: float = 0.0  # std of the Gaussian noise on expert actions
    stop_after_success: int | None = None


@dataclass
class SuiteRun:
    """One evaluation suite: its demos, post-pre-training and BC settings."""

    suite: str
    tasks: list[str] = field(default_factory=list)  # default: the protocol's five
    seeds: list[int] = field(default_factory=list)  # BC base seeds (default: the protocol's)
    protocol_overrides: list[str] = field(default_factory=list)  # SuiteProtocol key=value for demos and BC
    demo_base_seed: int = 5000  # demo episode seeds, away from the evaluation seeds
    demo_overrides: list[str] = field(default_factory=list)  # DemosConfig key=value (e.g. keep_failed=true)
    post_pretrain_overrides: list[str] = field(default_factory=list)  # e.g. data.frame_interval=2 (Table 5)
    attention_frames: list[int] = field(default_factory=lambda: [0, 40, 80])
    max_episodes: int | None = None  # this suite's cap on the sized episodes (default: sizing.max_episodes)

    def episode_cap(self, sizing: "Sizing") -> int:
        return int(self.max_episodes or sizing.max_episodes)


@dataclass
class Sizing:
    """How many episodes per evaluation: from the random-init floor's per-episode variance."""

    enabled: bool = True
    tasks: int = 5  # first tasks of each suite measured
    episodes: int = 4  # episodes per measured task (one base seed)
    target_half_width: float = 10.0  # points (0-100) of the suite average's paired-difference 95% interval
    min_episodes: int = 5
    max_episodes: int = 25


@dataclass
class Controls:
    """The control rows of every suite, through the same `stp bc` (docs/evaluation.md, "Control rows")."""

    rows: list[str] = field(default_factory=lambda: ["state", "blind"])  # the privileged state; proprio only
    positive: str = "pretrain/cpu_state"  # the supervised positive control's pre-training config ("": none)
    positive_overrides: list[str] = field(default_factory=list)  # e.g. max_steps=1200


@dataclass
class Proxies:
    """The low-noise proxies (`stp probe`) of every encoder, and their curves over the pre-training checkpoints, on
    a small demo set per suite recorded for them (its own seeds: no encoder post-pre-trained on these frames)."""

    enabled: bool = True
    tasks: int = 2  # the first tasks of each suite
    episodes: int = 10  # probe demos per task
    base_seed: int = 7000  # their episode seeds (demos 5000+, corpus 10000+, evaluation 100-424)


@dataclass
class BenchmarkConfig:
    out: str = "runs/benchmark_cpu"
    profile: str = "cpu"
    corpus: list[CorpusPart] = field(default_factory=list)
    image_size: int = 112  # corpus renders, pre-training, and every suite's protocol (all encoders see the same pixels)
    pretrain: dict[str, str] = field(default_factory=lambda: {"mae": "pretrain/bench_mae", "stp": "pretrain/bench_stp"})
    post_pretrain: dict[str, str] = field(default_factory=lambda: {"mae": "pretrain/bench_mae_post", "stp": "pretrain/bench_stp_post"})
    images_per_step: int = 64  # frames per optimizer step for both objectives: batch = this / frames per sample (same budget)
    pretrain_overrides: list[str] = field(default_factory=list)  # for both objectives
    post_pretrain_overrides: list[str] = field(default_factory=list)
    random_arch: str = "vit_tiny_patch8"  # the random-init floor: the pre-trained encoders' architecture
    baseline: str = "random-init"
    bootstrap_reps: int = 5000  # resamples of the report's and the verdict's intervals (eval.report.stats.BOOTSTRAP_REPS)
    suites: list[SuiteRun] = field(default_factory=list)
    sizing: Sizing = field(default_factory=Sizing)
    controls: Controls = field(default_factory=Controls)
    proxies: Proxies = field(default_factory=Proxies)
    maskvit: bool = True
    maskvit_config: str = "maskvit/cpu"
    maskvit_overrides: list[str] = field(default_factory=list)
    workers: int = 2
    bc_workers: int | None = None  # env worker processes of every `stp bc` (None: workers; 0: envs in the BC process)
    results_page: str = "docs/results-cpu.md"  # where the generated page goes ("" : {out}/results.md)
    command: str = "make benchmark-cpu"  # how this config is run (shown on the page)

    def validate(self) -> None:
        if not self.corpus:
            raise ValueError("corpus is empty: give at least one part")
        if not self.suites:
            raise ValueError("suites is empty")
        for part in self.corpus:
            if part.episodes < 1 or part.horizon < 1:
                raise ValueError(f"corpus part {part.suite}: episodes and horizon must be >= 1")
        if set(self.pretrain) != {"mae", "stp"} or set(self.post_pretrain) != {"mae", "stp"}:
            raise ValueError("pretrain and post_pretrain name exactly the objectives mae and stp")
        unknown = set(self.controls.rows) - {"state", "blind"}
        if unknown:
            raise ValueError(f"controls.rows: {sorted(unknown)} unknown; expected state and / or blind")
        if self.proxies.tasks < 1 or self.proxies.episodes < 2:
            raise ValueError("proxies: tasks must be >= 1 and episodes >= 2 (the probes cross-validate over episodes)")
        if self.bootstrap_reps < 100:
            raise ValueError(f"bootstrap_reps {self.bootstrap_reps}: at least 100 resamples are needed for a 95% interval")


def suite_protocol(cfg: BenchmarkConfig, run: SuiteRun):
    from eval.bc import BCConfig, load_protocol

    return load_protocol(BCConfig(encoder="", demos="", suite=run.suite, profile=cfg.profile,
                                  protocol_overrides=tuple(protocol_overrides(cfg, run))))


def protocol_overrides(cfg: BenchmarkConfig, run: SuiteRun) -> list[str]:
    """Renders and every encoder's input at the benchmark's image size."""
    return [f"image_size={cfg.image_size}", f"encoder_image_size={cfg.image_size}", *run.protocol_overrides]


def same_images(cfg: BenchmarkConfig, objective: str) -> int:
    """The batch size giving `images_per_step` frames per step (STP: pairs, MAE: single frames)."""
    from stp.config import load_config
    from stp.train_config import TrainConfig

    frames = load_config(TrainConfig, cfg.pretrain[objective], cfg.pretrain_overrides).data.num_frames
    if cfg.images_per_step % frames:
        raise ConfigError(f"images_per_step={cfg.images_per_step} is not a multiple of {objective}'s {frames} frames per sample")
    return cfg.images_per_step // frames
