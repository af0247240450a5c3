"""The benchmark's chain of stages (`run_benchmark`), each a real `stp` command run through stp.cli.main."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Sequence

from eval.benchmark.config import MASKVIT, BenchmarkConfig, CorpusPart, SuiteRun, protocol_overrides, same_images, suite_protocol
from eval.benchmark.page import write_page
from eval.benchmark.runner import Runner
from eval.benchmark.seeds import check_corpus, evaluation_seeds
from eval.benchmark.sizing import size_episodes
from stp.io import atomic_write


log = logging.getLogger("stp.benchmark")


def _set(overrides: Sequence[str]) -> list[str]:
    return [arg for o in overrides for arg in ("--set", o)]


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
        protocol = suite_protocol(cfg, run)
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
                   *_set([*protocol_overrides(cfg, run), *overrides]),
                   *[a for t in tasks for a in ("--task", t)], *[a for s in seeds for a in ("--seed", s)])

    random_init = f"random:{cfg.random_arch}:{cfg.image_size}"
    sizing_path = out / "sizing.json"
    if cfg.sizing.enabled:
        def sizing() -> None:
            results = {}
            for run in cfg.suites:
                protocol = suite_protocol(cfg, run)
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
            data = [a for task in run.tasks or suite_protocol(cfg, run).tasks for a in ("--data", demo_root(demos[run.suite], task))]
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
        protocol = suite_protocol(cfg, run)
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
        protocol = suite_protocol(cfg, run)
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
