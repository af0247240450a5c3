"""`make benchmark-cpu` / `stp benchmark`: random init vs MAE vs STP (frozen and post-pre-trained) and the MaskViT trunk.

    corpus (MetaWorld + DMControl + Kitchen motions, eval/suites/motions.py) -> composition.json
      -> demos of each suite's evaluation tasks
      -> sizing: per-episode variance of the random-init floor -> episodes per evaluation (sizing.json)
      -> tiny MAE and tiny STP pre-trained alike (configs/pretrain/bench_{mae,stp}.yaml)
      -> post-pre-training of both on each suite's demos (Table 5), each with its own objective
      -> (optional) the MaskViT trunk (`stp maskvit` videos / tokenizer / train)
      -> frozen BC of every encoder on every task and seed, identical episode seeds
      -> `stp report --baseline` (paired differences to the baseline), `stp attention`
      -> the results page (docs/results-cpu.md) with the commands, machine and wall time of every stage

Every stage runs real `stp` commands (in this process, through stp.cli.main) and, when it ends,
appends {stage, commands, seconds, ...} to `{out}/stages.jsonl`; a rerun skips the stages recorded
there (and the commands themselves resume: `stp pretrain --resume`, `stp bc` skips finished runs,
`stp demos` keeps finished episodes). Configured by configs/benchmark/{cpu,smoke}.yaml.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import shlex
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from eval.records import load_records
from stp.errors import ConfigError
from stp.io import append_jsonl, atomic_write, read_jsonl

log = logging.getLogger("stp.benchmark")

STAGE_LOG = "stages.jsonl"
HOW_TO_RUN = [
    "## How to run",
    "",
    "```",
    "make benchmark-cpu                                  # configs/benchmark/cpu.yaml; resumable: rerun to continue",
    "make benchmark-cpu BENCHMARK=benchmark/cpu_reduced  # the variant sized to fit 3 hours on 2 cores",
    "python -m eval.benchmark --config benchmark/cpu out=runs/b2 workers=2   # the same with key=value overrides",
    "python -m eval.benchmark --config benchmark/smoke   # the whole chain at tiny sizes (tests/test_benchmark.py)",
    "python -m eval.benchmark --config benchmark/cpu --estimate   # time per stage from configs/benchmark/costs.yaml",
    "```",
    "",
    "(`stp benchmark` is the same command once the package metadata is refreshed: `pip install --no-deps -e .`.)",
    "",
]
WHAT_IT_RUNS = [
    "## What it runs",
    "",
    "1. **Corpus** (`eval/suites/motions.py`, one LeRobot dataset per `task:motion`, every episode kept): MetaWorld tasks",
    "   sharing no object with the five evaluation tasks (noisy scripted experts and smooth random actions), dm_control",
    "   domains the DMControl suite does not evaluate (cartpole, pendulum, acrobot, hopper, ball_in_cup, point_mass:",
    "   random motions) plus reacher-easy (the sampling planner: the only non-evaluation task with a vectorised reward;",
    "   it shares the reacher domain with reacher-hard), the kitchen's top burner (noisy IK expert) and random joint",
    "   motions in the kitchen scene. Frames are recorded at 40 / 25 / 12.5 per simulated second (MetaWorld / DMControl /",
    "   Kitchen: 2, 2-4 and 1 control steps per frame), so the training frame interval (4 recorded frames) spans",
    "   0.1 / 0.16 / 0.32 s. The runner refuses corpus or demo seeds that any evaluation (or the sizing stage) resets",
    "   with, and corpus tasks that are (or share objects with) evaluation tasks; `corpus/composition.json` records",
    "   sources, episodes, frames, seeds and frame rates.",
    "2. **Tiny MAE and tiny STP trained alike** (configs/pretrain/bench_{mae,stp}.yaml on bench_stp_mae_shared.yaml):",
    "   ViT-tiny with 8 px patches at 112 px (196 patches: STP's 95% future mask keeps 9 visible, the paper's 9 of 196),",
    "   the same corpus, crops (0.8-1 for both), optimiser, schedule and steps. Same budget = **images seen** per step",
    "   and steps (`images_per_step`: STP pairs, MAE single frames); compute differs: samples/s and wall times below.",
    "   Loss curves (`metrics.jsonl`, `tb/`) and reconstruction previews (`previews/`) are in the run folders.",
    "3. **Post-pre-training** of both on each suite's demos (Table 5, bench_{mae,stp}_post.yaml), each keeping its",
    "   objective; frame interval 4 demo steps (MetaWorld, DMControl) and 2 (Kitchen, 12.5 Hz).",
    "4. **Frozen BC** of random init (`random:vit_tiny_patch8:112`: the same architecture and pixels), MAE, STP, MAE",
    "   post-PT, STP post-PT and the MaskViT trunk (`stp maskvit videos / tokenizer / train`, cpu profile; its encoder",
    "   sees 64 px frames, not the others' 112 px) on 5 + 5 + 5 tasks x 3 seeds, identical episode seeds.",
    "5. **Report**: `stp report --baseline random-init` over every results file (paired differences to random init,",
    "   and STP vs MAE), per-task tables, plots; `stp attention` of the five ViT",
    "   encoders side by side per suite.",
    "6. **Sizing**: the random-init floor is evaluated on each suite's tasks (one base seed); from its per-episode std s",
    "   (0-100 scale, pooled within tasks, as the report's intervals resample episodes within tasks) the episodes per",
    "   evaluation are the fewest n with 1.96 sqrt(2 s^2 / (tasks x seeds x n)) <= the target half-width of the suite",
    "   average's paired difference (a paired episode difference has variance <= 2 s^2; shared scenes make it",
    "   smaller), clipped to the config's range (`eval.benchmark.episodes_for`, `sizing.json`). A floor without",
    "   variance (it fails, or solves, every measured episode) says nothing about the encoders above it: the cap is",
    "   used. Seed-to-seed BC variance is not in this bound.",
    "",
]
# The MaskViT trunk's label (stage, run folder, encoder name). eval/ imports nothing of maskvit/ (tests/test_layering.py):
# its stages run the `stp maskvit` command by name and BC loads the checkpoint through the encoder-format registry.
MASKVIT = "maskvit-trunk"
# docs/maskvit.md, Commands (2-core AMD EPYC, shared): videos 105 s + tokenizer 87 s + 2985 s per 800 transformer
# steps, so 3 x 2985 s for the CPU profile's 2400 (configs/maskvit/cpu.yaml)
MASKVIT_SECONDS = 105.0 + 87.0 + 3 * 2985.0
Z95 = 1.959964  # two-sided 95% normal quantile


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
    suites: list[SuiteRun] = field(default_factory=list)
    sizing: Sizing = field(default_factory=Sizing)
    maskvit: bool = True
    maskvit_config: str = "maskvit/cpu"
    maskvit_overrides: list[str] = field(default_factory=list)
    workers: int = 2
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


# --------------------------------------------------------------------------------------------
# Stages: run, record, skip when recorded
# --------------------------------------------------------------------------------------------
class Runner:
    """Runs named stages once; each stage's commands and wall time go to {out}/stages.jsonl as it ends."""

    def __init__(self, cfg: BenchmarkConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.log_path = self.out / STAGE_LOG
        self.commands: list[str] = []

    def done(self) -> dict[str, dict[str, Any]]:
        return {r["stage"]: r for r in read_jsonl(self.log_path)} if self.log_path.is_file() else {}

    def stp(self, *argv: Any) -> None:
        """One `stp` command, in this process; a failure stops the benchmark with its exit status."""
        from stp.cli import main

        argv = [str(a) for a in argv]
        self.commands.append("stp " + shlex.join(argv))
        print(f"$ stp {shlex.join(argv)}", flush=True)
        status = main(argv)
        if status:
            raise RuntimeError(f"`stp {shlex.join(argv)}` exited with status {status}")

    def stage(self, name: str, body: Callable[[], Any]) -> None:
        if name in self.done():
            print(f"[benchmark] {name}: done ({self.done()[name]['seconds']:.0f} s), skipped", flush=True)
            return
        print(f"\n[benchmark] {name}", flush=True)
        self.commands = []
        start, started = time.perf_counter(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
        body()
        append_jsonl(self.log_path, {"stage": name, "commands": self.commands, "seconds": time.perf_counter() - start,
                                     "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})


def _protocol(cfg: BenchmarkConfig, run: SuiteRun):
    from eval.bc import BCConfig, load_protocol

    return load_protocol(BCConfig(encoder="", demos="", suite=run.suite, profile=cfg.profile,
                                  protocol_overrides=tuple(_protocol_overrides(cfg, run))))


def _protocol_overrides(cfg: BenchmarkConfig, run: SuiteRun) -> list[str]:
    """Renders and every encoder's input at the benchmark's image size."""
    return [f"image_size={cfg.image_size}", f"encoder_image_size={cfg.image_size}", *run.protocol_overrides]


def _set(overrides: Sequence[str]) -> list[str]:
    return [arg for o in overrides for arg in ("--set", o)]


def evaluation_seeds(cfg: BenchmarkConfig) -> set[int]:
    """Every episode seed any BC evaluation (or the sizing stage) of this benchmark can reset with."""
    seeds = set()
    for run in cfg.suites:
        protocol = _protocol(cfg, run)
        episodes = max(protocol.episodes, run.episode_cap(cfg.sizing), cfg.sizing.episodes)
        for base in run.seeds or protocol.seeds:
            seeds.update(range(int(base), int(base) + episodes))
    return seeds


def check_corpus(cfg: BenchmarkConfig) -> None:
    """No corpus task is an evaluation task (MetaWorld: nor shares its object), no corpus seed an evaluation seed."""
    from eval.corpus import held_out_tasks
    from eval.suites.base import get_suite
    from eval.suites.motions import split_task

    evaluation = evaluation_seeds(cfg)
    for part in cfg.corpus:
        suite = get_suite(part.suite)
        held = held_out_tasks(suite.evaluation_tasks) if part.suite == "metaworld" else set(suite.evaluation_tasks)
        bad = sorted({split_task(t)[0] for t in part.tasks} & held)
        if bad:
            raise ConfigError(f"corpus part {part.suite}: tasks {bad} are (or share objects with) evaluation tasks")
        seeds = set(range(part.base_seed, part.base_seed + 3 * part.episodes + 10))  # collect_demos' max attempts
        if seeds & evaluation:
            raise ConfigError(f"corpus part {part.suite}: base_seed {part.base_seed} reaches evaluation seeds "
                              f"{sorted(seeds & evaluation)[:5]}")
    for run in cfg.suites:
        protocol = _protocol(cfg, run)
        demo = set(range(run.demo_base_seed, run.demo_base_seed + 3 * protocol.num_demos + 10))
        if demo & evaluation:
            raise ConfigError(f"suites {run.suite}: demo_base_seed {run.demo_base_seed} reaches evaluation seeds "
                              f"{sorted(demo & evaluation)[:5]}")


def corpus_root(cfg: BenchmarkConfig, part: CorpusPart, task: str) -> Path:
    return Path(cfg.out) / "corpus" / part.suite / task.replace(":", "-")


def composition(cfg: BenchmarkConfig) -> dict[str, Any]:
    """Sources, episodes, frames, seeds and frame rates of the corpus, from each part's meta/stp_demos.json."""
    parts = []
    for part in cfg.corpus:
        tasks = {}
        for task in part.tasks:
            summary = json.loads((corpus_root(cfg, part, task) / "meta" / "stp_demos.json").read_text())
            info = summary["tasks"][task]
            tasks[task] = {"root": str(corpus_root(cfg, part, task)), "episodes": info["kept"], "seeds": info["seeds"],
                           "frames": summary["frames"], "fps": summary["fps"]}
        parts.append({"suite": part.suite, "action_noise": part.action_noise, "horizon": part.horizon, "tasks": tasks,
                      "episodes": sum(t["episodes"] for t in tasks.values()), "frames": sum(t["frames"] for t in tasks.values())})
    return {"parts": parts, "episodes": sum(p["episodes"] for p in parts), "frames": sum(p["frames"] for p in parts),
            "evaluation_seeds_avoided": [min(evaluation_seeds(cfg)), max(evaluation_seeds(cfg))]}


# --------------------------------------------------------------------------------------------
# Sizing from measured variance
# --------------------------------------------------------------------------------------------
def episodes_for(std: float, tasks: int, seeds: int, half_width: float) -> int:
    """Episodes per evaluation so that the suite average's paired difference has a 95% half-width <= target.

    A paired difference of two encoders on one episode seed has variance <= 2 std^2 (equality with
    uncorrelated outcomes; shared scenes make it smaller), averaged over tasks x seeds x episodes:
    half-width = Z95 * sqrt(2 std^2 / (tasks seeds episodes)).
    """
    if std <= 0:
        return 1
    return math.ceil(2 * (Z95 * std / half_width) ** 2 / (tasks * seeds))


def size_episodes(cfg: BenchmarkConfig, results: dict[str, Path]) -> dict[str, Any]:
    """Per suite: the random-init floor's per-episode std (0-100 scale), pooled within tasks -> episodes per evaluation.

    Pooled within tasks because the report's intervals resample episodes within tasks. A floor without variance
    (every measured episode failed, or all succeeded) says nothing about the encoders above it: the cap is used."""
    out = {}
    for run in cfg.suites:
        protocol = _protocol(cfg, run)
        per_task: dict[str, list[float]] = {}
        for record in load_records(results[run.suite]):
            if record.final:
                per_task.setdefault(record.task, []).extend(e.value for e in record.episode_results or ())
        variances = [np.var(v, ddof=1) for v in per_task.values() if len(v) > 1]
        std = float(np.sqrt(np.mean(variances))) if variances else 0.0
        tasks, seeds = len(run.tasks or protocol.tasks), len(run.seeds or protocol.seeds)
        cap = run.episode_cap(cfg.sizing)
        need = episodes_for(std, tasks, seeds, cfg.sizing.target_half_width) if std > 0 else cap
        chosen = int(min(max(need, cfg.sizing.min_episodes), cap))
        half = Z95 * math.sqrt(2 * std**2 / (tasks * seeds * chosen))
        out[run.suite] = {"measured_episodes": sum(len(v) for v in per_task.values()), "measured_tasks": len(per_task),
                          "floor_mean": float(np.mean([x for v in per_task.values() for x in v])) if per_task else 0.0,
                          "std": std, "needed": need, "episodes": chosen, "tasks": tasks, "seeds": seeds,
                          "half_width": half, "target": cfg.sizing.target_half_width,
                          "rule": "pooled within-task std" if std > 0 else "floor without variance: the cap"}
    return out


# --------------------------------------------------------------------------------------------
# The benchmark
# --------------------------------------------------------------------------------------------
def same_images(cfg: BenchmarkConfig, objective: str) -> int:
    """The batch size giving `images_per_step` frames per step (STP: pairs, MAE: single frames)."""
    from stp.config import load_config
    from stp.train_config import TrainConfig

    frames = load_config(TrainConfig, cfg.pretrain[objective], cfg.pretrain_overrides).data.num_frames
    if cfg.images_per_step % frames:
        raise ConfigError(f"images_per_step={cfg.images_per_step} is not a multiple of {objective}'s {frames} frames per sample")
    return cfg.images_per_step // frames


def demo_root(root: Path, task: str) -> Path:
    """`stp demos` writes one task's demos at its root, several tasks' at root/{task}."""
    from eval.bc import demo_root as find

    return find(root, task)


def latest(run_dir: Path) -> Path:
    from stp.train import latest_checkpoint

    checkpoint = latest_checkpoint(run_dir)
    if checkpoint is None:
        raise RuntimeError(f"{run_dir} has no checkpoint")
    return checkpoint


def run_benchmark(cfg: BenchmarkConfig) -> Path:
    cfg.validate()
    check_corpus(cfg)
    runner = Runner(cfg)
    out = runner.out
    total = time.perf_counter()

    corpus_roots = []
    for part in cfg.corpus:
        for task in part.tasks:  # one dataset per task: DMControl domains differ in action and state sizes
            root = corpus_root(cfg, part, task)
            corpus_roots.append(root)
            runner.stage(f"corpus-{part.suite}-{task}", lambda part=part, task=task, root=root: runner.stp(
                "demos", "--suite", f"{part.suite}-corpus", "--task", task, "--root", root, "--episodes", part.episodes,
                "--base-seed", part.base_seed, "--horizon", part.horizon, "--image-size", cfg.image_size, "--keep-failed",
                "--workers", cfg.workers, "--profile", cfg.profile, "one_dataset=true", f"action_noise={part.action_noise}",
                f"stop_after_success={'null' if part.stop_after_success is None else part.stop_after_success}"))

    def write_composition() -> None:
        with atomic_write(out / "corpus" / "composition.json") as tmp:
            tmp.write_text(json.dumps(composition(cfg), indent=2))
    runner.stage("corpus-composition", write_composition)

    demos = {}
    for run in cfg.suites:
        protocol = _protocol(cfg, run)
        demos[run.suite] = out / "demos" / run.suite
        runner.stage(f"demos-{run.suite}", lambda run=run, protocol=protocol: runner.stp(
            "demos", "--suite", run.suite, *[a for t in (run.tasks or protocol.tasks) for a in ("--task", t)],
            "--root", demos[run.suite], "--base-seed", run.demo_base_seed, "--episodes", protocol.num_demos,
            "--image-size", protocol.image_size, "--horizon", protocol.horizon, "--workers", cfg.workers,
            "--profile", cfg.profile, *run.demo_overrides))

    def bc(run: SuiteRun, name: str, encoder: str, folder: Path, overrides: Sequence[str], tasks: Sequence[str],
           seeds: Sequence[int]) -> None:
        runner.stp("bc", "--encoder", encoder, "--name", name, "--demos", demos[run.suite], "--suite", run.suite,
                   "--profile", cfg.profile, "--out", folder, "--workers", cfg.workers, "--no-progress",
                   *_set([*_protocol_overrides(cfg, run), *overrides]),
                   *[a for t in tasks for a in ("--task", t)], *[a for s in seeds for a in ("--seed", s)])

    random_init = f"random:{cfg.random_arch}:{cfg.image_size}"
    sizing_path = out / "sizing.json"
    if cfg.sizing.enabled:
        def sizing() -> None:
            results = {}
            for run in cfg.suites:
                protocol = _protocol(cfg, run)
                folder = out / "sizing" / run.suite
                bc(run, cfg.baseline, random_init, folder, [f"episodes={cfg.sizing.episodes}"],
                   list(run.tasks or protocol.tasks)[: cfg.sizing.tasks], list(run.seeds or protocol.seeds)[:1])
                results[run.suite] = folder / "results.jsonl"
            with atomic_write(sizing_path) as tmp:
                tmp.write_text(json.dumps(size_episodes(cfg, results), indent=2))
        runner.stage("sizing", sizing)
    sized = json.loads(sizing_path.read_text()) if sizing_path.is_file() else {}

    corpus_data = [a for root in corpus_roots for a in ("--data", root)]
    budget = {objective: [f"batch_size={same_images(cfg, objective)}", f"data.image_size={cfg.image_size}"]  # the pixels BC sees
              for objective in ("mae", "stp")}
    checkpoints: dict[str, Path] = {}
    for objective in ("mae", "stp"):
        run_dir = out / "pretrain" / objective
        runner.stage(f"pretrain-{objective}", lambda objective=objective, run_dir=run_dir: runner.stp(
            "pretrain", "--config", cfg.pretrain[objective], "--run-dir", run_dir, "--resume", *corpus_data,
            *cfg.pretrain_overrides, *budget[objective]))
        checkpoints[objective] = latest(run_dir)

    post: dict[tuple[str, str], Path] = {}
    for run in cfg.suites:
        for objective in ("mae", "stp"):
            run_dir = out / "post_pretrain" / run.suite / objective
            data = [a for task in run.tasks or _protocol(cfg, run).tasks for a in ("--data", demo_root(demos[run.suite], task))]
            runner.stage(f"post-pretrain-{run.suite}-{objective}", lambda objective=objective, run_dir=run_dir, data=data, run=run:
                         runner.stp("post-pretrain", "--init", checkpoints[objective], "--config", cfg.post_pretrain[objective],
                                    "--run-dir", run_dir, "--resume", *data, *cfg.pretrain_overrides,
                                    *cfg.post_pretrain_overrides, *run.post_pretrain_overrides, *budget[objective]))
            post[run.suite, objective] = latest(run_dir)

    maskvit = None
    if cfg.maskvit:
        maskvit_dir = out / MASKVIT
        command = cfg.maskvit_config.split("/")[0]  # `stp maskvit` (configs/maskvit/), reached by command name only
        def maskvit_stages() -> None:
            for step in ("videos", "tokenizer", "train"):
                runner.stp(command, step, "--config", cfg.maskvit_config, f"run_dir={maskvit_dir}", *cfg.maskvit_overrides)
        runner.stage(MASKVIT, maskvit_stages)
        maskvit = next(maskvit_dir.glob("*.safetensors"))  # the trained model + tokenizer (`stp maskvit train`)

    results = []
    for run in cfg.suites:
        protocol = _protocol(cfg, run)
        episodes = [f"episodes={sized[run.suite]['episodes']}"] if run.suite in sized else []
        encoders = [(cfg.baseline, random_init), ("mae", checkpoints["mae"]), ("stp", checkpoints["stp"]),
                    ("mae-post", post[run.suite, "mae"]), ("stp-post", post[run.suite, "stp"])]
        if maskvit is not None:
            encoders.append((MASKVIT, maskvit))
        for name, encoder in encoders:
            folder = out / "bc" / run.suite / name
            results.append(folder / "results.jsonl")
            runner.stage(f"bc-{run.suite}-{name}", lambda run=run, name=name, encoder=encoder, folder=folder, protocol=protocol:
                         bc(run, name, str(encoder), folder, episodes, run.tasks or protocol.tasks, run.seeds or protocol.seeds))

    def report() -> None:
        runner.stp("report", *results, "--out", out / "report", "--baseline", cfg.baseline)
        # STP - MAE on the same episodes: the frozen pair over all suites; the post-pre-trained pair per suite (each
        # suite has its own post-pre-trained checkpoints, which the report keys by identity, not by name).
        pair = [r for r in results if r.parent.name in ("mae", "stp")]
        runner.stp("report", *pair, "--out", out / "report_stp_vs_mae", "--baseline", "mae")
        for run in cfg.suites:
            pair = [r for r in results if r.parent.name in ("mae-post", "stp-post") and r.parent.parent.name == run.suite]
            runner.stp("report", *pair, "--out", out / "report_stp-post_vs_mae-post" / run.suite, "--baseline", "mae-post")
    runner.stage("report", report)

    for run in cfg.suites:
        protocol = _protocol(cfg, run)
        task = (run.tasks or protocol.tasks)[0]
        labels = [cfg.baseline, "mae", "stp", "mae-post", "stp-post"]
        specs = [random_init, checkpoints["mae"], checkpoints["stp"], post[run.suite, "mae"], post[run.suite, "stp"]]
        runner.stage(f"attention-{run.suite}", lambda run=run, task=task, labels=labels, specs=specs, protocol=protocol: runner.stp(
            "attention", *[a for s in specs for a in ("--encoder", s)], "--labels", *labels,
            "--dataset", demo_root(demos[run.suite], task), "--camera", f"observation.images.{protocol.cameras[0]}", "--frames", *run.attention_frames,
            "--encoder-image-size", cfg.image_size, "--out", out / "attention" / run.suite))

    page = Path(cfg.results_page) if cfg.results_page else out / "results.md"
    runner.stage("results-page", lambda: write_page(cfg, page, time.perf_counter() - total))
    print(f"\nresults page: {page}")
    return page


# --------------------------------------------------------------------------------------------
# The results page
# --------------------------------------------------------------------------------------------
def machine() -> str:
    import torch

    model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").is_file() else platform.processor()
    return (f"{model}, {os.cpu_count()} CPU cores visible, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, torch {torch.__version__}")


def _pretrain_rows(out: Path, rel: Callable[[Path], str]) -> list[str]:
    """The pre-training table; `rel` publishes a run file next to the page and returns its link."""
    rows = ["| run | objective | steps | images seen | final loss | mean samples/s | loss curve, last preview |",
            "|---|---|---|---|---|---|---|"]
    for metrics in sorted(out.glob("**/metrics.jsonl")):
        if MASKVIT in metrics.parts or "bc" in metrics.parts:
            continue
        records = [r for r in read_jsonl(metrics) if "loss" in r]
        config = (metrics.parent / "config.yaml")
        if not records or not config.is_file():
            continue
        from stp.config import load_config
        from stp.train_config import TrainConfig

        train = load_config(TrainConfig, config)
        images = records[-1]["step"] * train.batch_size * train.accum_iter * train.data.num_frames
        speed = np.mean([r["samples_per_s"] for r in records if "samples_per_s" in r]) if records else float("nan")
        previews = sorted((metrics.parent / "previews").glob("*.png"))
        links = f"[metrics.jsonl]({rel(metrics)})" + (f", [{previews[-1].name}]({rel(previews[-1])})" if previews else "")
        rows.append(f"| {metrics.parent.relative_to(out)} | {train.model.name} | {records[-1]['step']} | {images} | "
                    f"{records[-1]['loss']:.4f} | {speed:.1f} | {links} |")
    return rows


def write_page(cfg: BenchmarkConfig, page: Path, seconds: float) -> None:
    """docs/results-cpu.md from the run folder: how to run, machine, stages, corpus, sizing, the report."""
    out = Path(cfg.out)
    stages = read_jsonl(out / STAGE_LOG)

    assets = page.with_suffix("")  # docs/results-cpu/: the run's plots and records, so the page's links work in git

    def rel(path: Path) -> str:
        """Copy a file of the run folder into the page's asset folder; its link from the page."""
        path = Path(path)
        if path.is_file() and path.resolve().is_relative_to(out.resolve()):
            target = assets / path.resolve().relative_to(out.resolve())
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
            path = target
        return os.path.relpath(path, page.parent)

    lines = [
        "# CPU benchmark: random init vs MAE vs STP (frozen, post-pre-trained) and the MaskViT trunk",
        "",
        f"Generated by `{cfg.command}` (eval/benchmark.py, config `{cfg.out}/config.yaml`) on "
        f"{time.strftime('%Y-%m-%d')}. Every number below comes from that run folder ({cfg.out}).",
        "",
        *HOW_TO_RUN,
        *WHAT_IT_RUNS,
        f"Stages and their wall time are appended to `{cfg.out}/{STAGE_LOG}` as each ends; a rerun skips recorded stages.",
        "",
        f"Machine: {machine()}. Total wall time of this invocation: {seconds / 60:.1f} min "
        f"(sum over all recorded stages: {sum(s['seconds'] for s in stages) / 60:.1f} min).",
        "",
        "## Stages",
        "",
        "| stage | wall time (s) | finished | commands |",
        "|---|---|---|---|",
    ]
    for s in stages:
        commands = "<br>".join(f"`{c}`" for c in s["commands"]) or "(python: eval/benchmark.py)"
        lines.append(f"| {s['stage']} | {s['seconds']:.1f} | {s['finished']} | {commands} |")
    comp_path = out / "corpus" / "composition.json"
    if comp_path.is_file():
        comp = json.loads(comp_path.read_text())
        lines += ["", "## Pre-training corpus", "",
                  f"{comp['episodes']} episodes, {comp['frames']} frames; episode seeds avoid every evaluation seed "
                  f"({comp['evaluation_seeds_avoided'][0]}-{comp['evaluation_seeds_avoided'][1]}). Composition: "
                  f"`{rel(comp_path)}`.", "",
                  "| simulator | task:motion | recorded fps | action noise | episodes | frames | seeds |",
                  "|---|---|---|---|---|---|---|"]
        for part in comp["parts"]:
            for task, info in part["tasks"].items():
                seeds = info["seeds"]
                span = f"{seeds[0]}-{seeds[-1]}" if seeds else "-"
                lines.append(f"| {part['suite']} | {task} | {info['fps']} | {part['action_noise']} | {info['episodes']} | "
                             f"{info['frames']} | {span} |")
    lines += ["", "## Pre-training and post-pre-training", "",
              "Same budget = the same images seen and the same steps (STP: pairs, MAE: single frames); compute is "
              "the samples/s and the stage wall times.", "", *_pretrain_rows(out, rel)]
    sizing_path = out / "sizing.json"
    if sizing_path.is_file():
        lines += ["", "## Sizing (episodes per evaluation from measured variance)", "",
                  "The random-init floor is evaluated on each suite's tasks; its per-episode std (0-100, pooled within tasks) gives "
                  "the episodes per evaluation at which the suite average's paired difference to random init has a 95% "
                  "half-width at most the target (variance of a paired episode difference <= 2 std^2; "
                  "`eval.benchmark.episodes_for`), clipped to the configured range.", "",
                  "| suite | measured tasks, episodes | floor mean | std (pooled within tasks) | rule | needed | chosen | tasks x seeds | half-width | target |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for suite, s in json.loads(sizing_path.read_text()).items():
            lines.append(f"| {suite} | {s['measured_tasks']}, {s['measured_episodes']} | {s['floor_mean']:.1f} | "
                         f"{s['std']:.1f} | {s['rule']} | {s['needed']} | {s['episodes']} | "
                         f"{s['tasks']} x {s['seeds']} | {s['half_width']:.1f} | {s['target']} |")
        lines += ["", *scale_lines(json.loads(sizing_path.read_text()))]
    results = sorted(out.glob("bc/*/*/results.jsonl"))
    if results:
        lines += ["", *verdict_lines(cfg, results)]
        lines += ["", "Records (reproduce every table: `stp report " + " ".join(rel(r) for r in results)
                  + f" --baseline {cfg.baseline}`)."]
    reports = [("report", f"Results (`stp report`, baseline {cfg.baseline})"), ("report_stp_vs_mae", "STP vs MAE (paired, baseline mae)")]
    reports += [(f"report_stp-post_vs_mae-post/{run.suite}", f"{run.suite}: STP post-PT vs MAE post-PT (paired, baseline mae-post)")
                for run in cfg.suites]
    for folder, title in reports:
        report = out / folder / "report.md"
        if not report.is_file():
            continue
        lines += ["", f"## {title}", ""]
        lines += [report.read_text().replace("\n## ", "\n### ").replace("## BC results", "### BC results"), ""]
        lines += [f"![{plot.stem}]({rel(plot)})" for plot in sorted((out / folder).glob("*.png"))]
    attention = sorted((out / "attention").glob("*/attention.png"))
    if attention:
        lines += ["", "## Attention maps ([CLS], last layer; rows: encoders)", ""]
        lines += [f"{a.parent.name}: ![{a.parent.name}]({rel(a)})" for a in attention]
    try:
        lines += ["", *estimate_section([(f"this run's config (`{cfg.out}/config.yaml`)", cfg)])]
    except (KeyError, ConfigError, FileNotFoundError) as error:  # no unit costs for this config's suites
        lines += ["", f"(no time estimate: {error})"]
    page.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(page) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


PAPER_GAPS = (4.1, 3.9)  # STP paper Table 1: STP - MAE on the weighted average, frozen (59.6 -> 63.7) and post-PT (72.5 -> 76.4)
PAPER_GAP_HALF_WIDTH = 4.0  # the half-width that resolves a gap of about that size


def scale_lines(sizing: dict[str, Any]) -> list[str]:
    """Markdown: this run's scale against the paper's, and the episodes a paper-sized gap would need."""
    lines = ["## This scale and the paper's", "",
             "The STP paper pre-trains ViT-B/16 at 224 px on 3.8M EgoClip clips for 50 epochs at batch 4096 (its Table 4), "
             "and evaluates with 25-50 episodes x 3 seeds per task. Here: ViT-tiny, 112 px, a sim-rendered corpus and the "
             "steps in the pre-training table. The paper's STP - MAE gaps are small: "
             f"+{PAPER_GAPS[0]} (frozen) and +{PAPER_GAPS[1]} (post-pre-trained) on its weighted average (Table 1). "
             "Resolving a gap that size (95% half-width at most the gap) with this run's floor variance and tasks x seeds "
             "would take, per evaluation:", "",
             f"| suite | floor std | tasks x seeds | episodes for a half-width of {PAPER_GAP_HALF_WIDTH:g} points | this run's episodes | its half-width |",
             "|---|---|---|---|---|---|"]
    for suite, s in sizing.items():
        lines.append(f"| {suite} | {s['std']:.1f} | {s['tasks']} x {s['seeds']} | "
                     f"{episodes_for(s['std'], s['tasks'], s['seeds'], PAPER_GAP_HALF_WIDTH)} | {s['episodes']} | {s['half_width']:.1f} |")
    lines += ["", "(The bound assumes uncorrelated paired episodes; shared scenes make the true interval narrower, and "
              "seed-to-seed BC variance, which it leaves out, wider.)"]
    return lines


def verdict_lines(cfg: BenchmarkConfig, results: Sequence[Path]) -> list[str]:
    """Markdown: per suite, every pre-trained encoder's paired difference to the floor and STP - MAE (frozen and
    post-pre-trained), at the last evaluation, and whether the decisiveness target is met."""
    from eval.records import read_records
    from eval.report import collect_runs, comparisons, paired

    runs, _ = collect_runs(read_records(results))
    pairs = [(name, cfg.baseline) for name in ("mae", "stp", "mae-post", "stp-post", MASKVIT)]
    pairs += [("stp", "mae"), ("stp-post", "mae-post")]
    lines = ["## Verdict (last evaluation, paired on identical episode seeds)", "",
             "Suite averages of the paired difference (points, 0-100; DMControl: score), 95% stratified-bootstrap "
             "interval over episodes within tasks (rliable), and P(improvement). \"decides\": the interval excludes zero.",
             "", "| suite | encoder | vs | difference [95%] | decides | P(improvement) [95%] |", "|---|---|---|---|---|---|"]
    decided: dict[str, list[str]] = {}
    for run in cfg.suites:
        suite_runs = [r for r in runs if r.suite == run.suite]
        if not suite_runs:
            continue
        found = comparisons(suite_runs)
        if len(found) != 1:
            lines.append(f"| {run.suite} | - | - | {len(found)} protocols among its results: not compared | - | - |")
            continue
        rows = {r.name: r.row for r in suite_runs}  # the benchmark's encoder names; one checkpoint each per suite
        for name, base in pairs:
            if name not in rows or base not in rows:
                continue
            result = paired(found[0], rows[base], rows[name], "last")
            cell = result.suites.get(run.suite)
            if cell is None:
                lines.append(f"| {run.suite} | {name} | {base} | not paired: {'; '.join(result.failures) or 'no shared seeds'} | - | - |")
                continue
            decides = cell.low > 0 or cell.high < 0
            if decides and base == cfg.baseline:
                decided.setdefault(run.suite, []).append(name)
            poi = result.poi.get(run.suite)
            lines.append(f"| {run.suite} | {name} | {base} | {cell.mean:+.1f} [{cell.low:+.1f}, {cell.high:+.1f}] | "
                         f"{'yes' if decides else 'no'} | {'-' if poi is None else f'{poi[0]:.2f} [{poi[1]:.2f}, {poi[2]:.2f}]'} |")
    met = len(decided) >= 2
    lines += ["", f"Target (a pre-trained encoder's interval against {cfg.baseline} excludes zero on the suite average in "
              f"at least two of the three suites): **{'met' if met else 'not met'}**; suites where one does: "
              + (", ".join(f"{s} ({', '.join(n)})" for s, n in decided.items()) or "none") + "."]
    return lines


# --------------------------------------------------------------------------------------------
# Time estimate
# --------------------------------------------------------------------------------------------
def estimate(cfg: BenchmarkConfig, costs: dict[str, float]) -> list[tuple[str, float]]:
    """(stage, seconds) from unit costs: seconds per recorded corpus frame / expert demo step / env step in BC
    evaluation (per suite, `{suite}_frame`, `{suite}_demo_step`, `{suite}_eval_step`), per pre-training step
    (`pretrain_step_{objective}`), per embedded demo frame (`encode_image`), per MaskViT run (`maskvit`).
    Upper bounds where episodes end early (successes, kitchen holds); BC training itself (seconds) is left out."""
    from eval.bc import evaluation_epochs

    rows = []
    for part in cfg.corpus:
        frames = len(part.tasks) * part.episodes * part.horizon
        rows.append((f"corpus-{part.suite}", frames * costs[f"{part.suite}_frame"] / cfg.workers))
    for run in cfg.suites:
        p = _protocol(cfg, run)
        rows.append((f"demos-{run.suite}", len(run.tasks or p.tasks) * p.num_demos * p.horizon * costs[f"{run.suite}_demo_step"] / cfg.workers))
    for run in cfg.suites:
        p = _protocol(cfg, run)
        if cfg.sizing.enabled:
            steps = min(cfg.sizing.tasks, len(run.tasks or p.tasks)) * cfg.sizing.episodes * p.horizon * len(
                evaluation_epochs(p.bc_epochs, p.bc_eval_every))
            rows.append((f"sizing-{run.suite}", steps * costs[f"{run.suite}_eval_step"]))
    from stp.config import load_config
    from stp.train_config import TrainConfig

    for objective in ("mae", "stp"):
        steps = load_config(TrainConfig, cfg.pretrain[objective], cfg.pretrain_overrides).max_steps
        rows.append((f"pretrain-{objective}", steps * costs[f"pretrain_step_{objective}"]))
        post = load_config(TrainConfig, cfg.post_pretrain[objective], cfg.pretrain_overrides + cfg.post_pretrain_overrides).max_steps
        rows.append((f"post-pretrain-{objective} (x{len(cfg.suites)} suites)", len(cfg.suites) * post * costs[f"pretrain_step_{objective}"]))
    if cfg.maskvit:
        rows.append((MASKVIT, costs[MASKVIT]))
    encoders = 5 + int(cfg.maskvit)
    for run in cfg.suites:
        p = _protocol(cfg, run)
        frames = len(run.tasks or p.tasks) * p.num_demos * p.horizon * len(p.cameras)
        rows.append((f"embed-{run.suite} ({encoders} encoders x <= {frames} demo frames)",
                     encoders * frames * costs["encode_image"] / cfg.workers))  # torch runs the encoder on every core
    for run in cfg.suites:
        p = _protocol(cfg, run)
        evaluations = len(evaluation_epochs(p.bc_epochs, p.bc_eval_every))
        episodes = run.episode_cap(cfg.sizing) if cfg.sizing.enabled else p.episodes
        steps = encoders * len(run.tasks or p.tasks) * len(run.seeds or p.seeds) * evaluations * episodes * p.horizon
        rows.append((f"bc-{run.suite} ({encoders} encoders, <= {episodes} episodes)", steps * costs[f"{run.suite}_eval_step"]))
    return rows


def measure_costs(cfg: BenchmarkConfig, steps: int = 10) -> dict[str, float]:
    """Unit costs for `estimate`, in CPU seconds of one process (run it with OMP_NUM_THREADS=1): env steps with
    renders, experts, corpus motions, the frozen encoder per image and a pre-training step of each objective.
    CPU time, not wall time, so that a shared machine's load does not inflate them (renderer threads count)."""
    import torch

    from eval.bc import BCConfig
    from eval.suites.base import get_suite
    from eval.suites.motions import split_task
    from stp.config import load_config
    from stp.formats import load_encoder
    from stp.precision import autocast, resolve_precision
    from stp.pretrain import build_model
    from stp.train_config import TrainConfig

    torch.set_num_threads(1)
    clock = time.process_time  # this process' CPU seconds: what a quiet core would take, whatever the machine's load
    costs: dict[str, float] = {}
    encoder = load_encoder(f"random:{cfg.random_arch}:{cfg.image_size}")
    encoder.set_precision(resolve_precision(BCConfig.amp, "cpu"))  # what `stp bc` runs at by default
    images = torch.rand(8, 3, cfg.image_size, cfg.image_size)
    with torch.no_grad():
        encoder(images)
        start = clock()
        encoder(images)
    costs["encode_image"] = (clock() - start) / len(images)

    def timed(suite_name: str, task: str, act: str, noise: float = 0.0) -> float:
        suite = get_suite(suite_name)
        protocol = suite.protocol(cfg.profile)
        with suite.make_env(task, cameras=tuple(protocol.cameras) if "corpus" not in suite_name else None,
                            image_size=cfg.image_size, render=protocol.render) as env:
            expert = suite.make_expert(env, action_noise=noise) if act == "expert" or "corpus" in suite_name else None
            observation = env.reset(cfg.corpus[0].base_seed)
            if expert is not None:
                expert.reset(cfg.corpus[0].base_seed)
            rng = np.random.default_rng(0)
            start = clock()
            for _ in range(steps):
                action = expert.act(observation) if expert is not None else rng.uniform(env.action_low, env.action_high)
                observation, _, done, _ = env.step(action)
                if done:
                    observation = env.reset(cfg.corpus[0].base_seed)
            return (clock() - start) / steps

    for run in cfg.suites:
        protocol = _protocol(cfg, run)
        task = (run.tasks or protocol.tasks)[0]
        env_step = timed(run.suite, task, "random")
        costs[f"{run.suite}_eval_step"] = env_step / max(1, cfg.workers) + len(protocol.cameras) * costs["encode_image"]
        costs[f"{run.suite}_demo_step"] = timed(run.suite, task, "expert")
    for part in cfg.corpus:
        by_motion = {}
        for task in part.tasks:
            by_motion.setdefault(split_task(task)[1], task)
        measured = {m: timed(f"{part.suite}-corpus", t, m, part.action_noise) for m, t in by_motion.items()}
        costs[f"{part.suite}_frame"] = float(np.mean([measured[split_task(t)[1]] for t in part.tasks]))
    for objective in ("mae", "stp"):
        train = load_config(TrainConfig, cfg.pretrain[objective], cfg.pretrain_overrides)
        model = build_model(train)
        optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
        batch_size = same_images(cfg, objective)
        frames = torch.rand(batch_size, train.data.num_frames, 3, cfg.image_size, cfg.image_size)
        batch = {"frames": frames, "mask_noise": torch.rand(batch_size, train.data.num_frames, model.num_patches)}
        times = []
        for k in range(4):
            start = clock()
            with autocast(resolve_precision(train.amp, "cpu"), "cpu"):
                loss = model(batch)["loss"]
            loss.backward()
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
            times.append(clock() - start)
        costs[f"pretrain_step_{objective}"] = float(np.mean(times[1:]))
    return costs


def estimate_section(configs: Sequence[tuple[str, BenchmarkConfig]], costs_name: str = "benchmark/costs") -> list[str]:
    """Markdown: the per-stage estimate of each (label, config) from the measured unit costs."""
    from stp.config import resolve_config_path

    header = resolve_config_path(costs_name).read_text().splitlines()[0].lstrip("# ")
    costs = _read_costs(costs_name)
    lines = ["## Time estimate per stage", "",
             f"Unit costs {header} (CPU seconds of one process, so the machine's load does not inflate them); "
             "`--estimate` turns them into minutes. Upper bounds (episodes that end early cost less); process start-up, "
             f"BC training and the report are left out; maskvit is docs/maskvit.md's figure ({MASKVIT_SECONDS / 60:.0f} min: "
             "videos 105 s + tokenizer 87 s + 3 x the 2985 s measured for 800 of the profile's 2400 transformer steps), "
             "not measured here.", ""]
    for label, cfg in configs:
        rows = estimate(cfg, costs)
        lines += [f"{label}:", "", "| stage | minutes |", "|---|---|"]
        lines += [f"| {stage} | {seconds / 60:.1f} |" for stage, seconds in rows]
        lines += [f"| **total** | **{sum(s for _, s in rows) / 60:.1f}** |", ""]
    return lines


def write_plan(page: Path) -> None:
    """The page before any run: how to run, what runs, the estimates (the run replaces it with its results)."""
    from stp.config import load_config

    lines = ["# CPU benchmark: random init vs MAE vs STP (frozen, post-pre-trained) and the MaskViT trunk", "",
             "**Not run yet.** The benchmark overwrites this page (stage `results-page`) with the commands, machine and",
             "wall time of every stage, the corpus composition, the sizing, `stp report`'s tables and plots, and the",
             "attention maps of its run; no result is written here by hand. This version: `python -m eval.benchmark",
             f"--plan {page}`. The chain runs end to end at tiny sizes (configs/benchmark/smoke.yaml,",
             "tests/test_benchmark.py::test_benchmark_smoke_end_to_end).", "",
             *HOW_TO_RUN, *WHAT_IT_RUNS, *estimate_section([(f"configs/{name}.yaml", load_config(BenchmarkConfig, name))
                                                                 for name in ("benchmark/cpu", "benchmark/cpu_reduced")]),
             "The whole (cpu.yaml) does not fit 3 hours on 2 cores: rollouts dominate (DMControl's 1000-step episodes and",
             "the kitchen's two-view renders, x 6 encoders x 15 tasks x 3 seeds x 2 evaluation points x up to 25",
             "episodes). cpu_reduced.yaml fits by the estimate; what it gives up is listed at its top (one evaluation",
             "point, at most 2 episodes per evaluation, 250-step DMControl episodes, 300 pre-training steps, no MaskViT).",
             "With 2 episodes x 3 seeds x 5 tasks per suite a paired interval excludes zero only for large differences;",
             "the run's sizing table states the half-width those episodes reach.", ""]
    with atomic_write(page) as tmp:
        tmp.write_text("\n".join(lines))


# --------------------------------------------------------------------------------------------
# Command
# --------------------------------------------------------------------------------------------
def _main(args: argparse.Namespace) -> int:
    from stp.config import load_config, save_config

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = load_config(BenchmarkConfig, args.config, args.overrides)
    if args.plan:
        write_plan(Path(args.plan))
        print(f"wrote {args.plan}")
        return 0
    if args.measure_costs:
        costs = measure_costs(cfg)
        text = "".join(f"{k}: {v:.6g}\n" for k, v in costs.items())
        print(text, end="")
        if args.measure_costs != "-":
            with atomic_write(Path(args.measure_costs)) as tmp:
                tmp.write_text(f"# measured by `python -m eval.benchmark --config {args.config} --measure-costs {args.measure_costs}` "
                               f"on {time.strftime('%Y-%m-%d %H:%M')} ({machine()}), OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}\n"
                               + text)
        return 0
    if args.estimate:
        rows = estimate(cfg, _read_costs(args.costs))
        for stage, seconds in rows:
            print(f"{stage:50s} {seconds / 60:8.1f} min")
        print(f"{'total':50s} {sum(s for _, s in rows) / 60:8.1f} min")
        return 0
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    save_config(cfg, Path(cfg.out) / "config.yaml")
    run_benchmark(cfg)
    return 0


def _read_costs(name: str) -> dict[str, float]:
    from stp.config import read_yaml, resolve_config_path

    costs = {k: float(v) for k, v in read_yaml(resolve_config_path(name)).items()}
    costs.setdefault(MASKVIT, MASKVIT_SECONDS)
    return costs


def register(parser: argparse.ArgumentParser) -> None:
    """The CPU benchmark: corpus -> MAE / STP -> post-pre-training -> BC on 15 tasks -> report (resumable)."""
    parser.add_argument("--config", default="benchmark/cpu", help="benchmark config (default configs/benchmark/cpu.yaml)")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="e.g. out=runs/bench2 workers=2")
    parser.add_argument("--estimate", action="store_true", help="print the time estimate per stage instead of running")
    parser.add_argument("--costs", default="benchmark/costs", help="unit costs for --estimate (configs/benchmark/costs.yaml)")
    parser.add_argument("--plan", metavar="PAGE", help="write the page of a benchmark not yet run (how to run, estimates)")
    parser.add_argument("--measure-costs", metavar="PATH", help="measure the unit costs and write them to PATH ('-': print only)")
    parser.set_defaults(func=_main)


if __name__ == "__main__":
    import sys

    _parser = argparse.ArgumentParser(description=register.__doc__)
    register(_parser)
    _args = _parser.parse_args(sys.argv[1:])
    raise SystemExit(_args.func(_args))
