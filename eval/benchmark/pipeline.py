"""The benchmark's chain of stages (`run_benchmark`), each a real `stp` command run through stp.cli.main."""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path
from typing import Any, Sequence

from eval.bc import demo_root  # `stp demos` writes one dataset per task, root/{task}
from eval.benchmark.config import MASKVIT, POSITIVE, BenchmarkConfig, CorpusPart, SuiteRun, protocol_overrides, same_images, suite_protocol
from eval.benchmark.page import report_jobs, write_page
from eval.benchmark.runner import Runner
from eval.benchmark.seeds import check_corpus, evaluation_seeds
from eval.benchmark.sizing import size_episodes
from eval.collect import SUMMARY_FILE, demo_summary
from stp.errors import DataError
from stp.io import write_text_atomic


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
            summary = demo_summary(corpus_root(cfg, part, task))
            if summary is None:
                raise DataError(f"{corpus_root(cfg, part, task)}: no {SUMMARY_FILE} (not a corpus part written by `stp demos`)")
            info = summary["tasks"][task]
            tasks[task] = {"root": str(corpus_root(cfg, part, task)), "episodes": info["kept"], "seeds": info["seeds"],
                           "frames": summary["frames"], "fps": summary["fps"]}
        parts.append({"suite": part.suite, "action_noise": part.action_noise, "horizon": part.horizon, "tasks": tasks,
                      "episodes": sum(t["episodes"] for t in tasks.values()), "frames": sum(t["frames"] for t in tasks.values())})
    return {"parts": parts, "episodes": sum(p["episodes"] for p in parts), "frames": sum(p["frames"] for p in parts),
            "evaluation_seeds_avoided": [min(evaluation_seeds(cfg)), max(evaluation_seeds(cfg))]}


def state_size(root: Path) -> int:
    """The privileged state's size in a LeRobot demo dataset (its features, as LeRobot reads them)."""
    from stp.data.lerobot import open_dataset
    from stp.data.sources import STATE_KEY

    feature = open_dataset(root).meta.features.get(STATE_KEY)
    if feature is None:
        raise DataError(f"{root}: no {STATE_KEY} (demos without the privileged state)")
    return int(feature["shape"][0])


def latest(run_dir: Path) -> Path:
    from stp.train import latest_checkpoint

    checkpoint = latest_checkpoint(run_dir)
    if checkpoint is None:
        raise RuntimeError(f"{run_dir} has no checkpoint")
    return checkpoint


def run_benchmark(cfg: BenchmarkConfig) -> Path:
    """Every stage in order (each skipped when {out}/stages.jsonl records it); the results page's path."""
    cfg.validate()
    check_corpus(cfg)
    total = time.perf_counter()
    chain = Chain(cfg, Runner(cfg))
    chain.corpus()
    chain.demos()
    chain.proxy_demos()
    chain.sizing()
    chain.pretrain()
    chain.proxy_curves()
    chain.post_pretrain()
    chain.positive_control()
    chain.maskvit_trunk()
    chain.proxies()
    chain.bc()
    chain.report()
    chain.attention()
    page = Path(cfg.results_page) if cfg.results_page else chain.out / "results.md"
    chain.runner.stage("results-page", lambda: write_page(cfg, page, time.perf_counter() - total), cfg, rewrites=True)
    print(f"\nresults page: {page}")
    return page


class Chain:
    """The benchmark's stages; each method runs one group of them and keeps what later ones need."""

    def __init__(self, cfg: BenchmarkConfig, runner: Runner):
        self.cfg, self.runner, self.out = cfg, runner, runner.out
        self.random_init = f"random:{cfg.random_arch}:{cfg.image_size}"
        self.corpus_roots: list[Path] = []
        self.demo_roots: dict[str, Path] = {}
        self.sized: dict[str, Any] = {}
        self.checkpoints: dict[str, Path] = {}
        self.post: dict[tuple[str, str], Path] = {}
        self.maskvit: Path | None = None
        self.positive: dict[str, Path] = {}
        self.results: list[Path] = []

    def corpus(self) -> None:
        cfg, runner = self.cfg, self.runner
        for part in cfg.corpus:
            for task in part.tasks:  # one dataset per task: DMControl domains differ in action and state sizes
                root = corpus_root(cfg, part, task)
                self.corpus_roots.append(root)
                runner.stage(f"corpus-{part.suite}-{task}", lambda part=part, task=task, root=root: runner.stp(
                    "demos", "--suite", f"{part.suite}-corpus", "--task", task, "--root", root, "--episodes", part.episodes,
                    "--base-seed", part.base_seed, "--horizon", part.horizon, "--image-size", cfg.image_size, "--keep-failed",
                    "--workers", cfg.workers, "--profile", cfg.profile, "one_dataset=true", f"action_noise={part.action_noise}",
                    f"stop_after_success={'null' if part.stop_after_success is None else part.stop_after_success}"),
                    (part, task, cfg.image_size, cfg.profile))

        def write_composition() -> None:
            write_text_atomic(self.out / "corpus" / "composition.json", json.dumps(composition(cfg), indent=2))
        runner.stage("corpus-composition", write_composition, cfg.corpus, rewrites=True)

    def demos(self) -> None:
        cfg, runner = self.cfg, self.runner
        for run in cfg.suites:
            protocol = suite_protocol(cfg, run)
            root = self.demo_roots[run.suite] = self.out / "demos" / run.suite
            runner.stage(f"demos-{run.suite}", lambda run=run, protocol=protocol, root=root: runner.stp(
                "demos", "--suite", run.suite, *[a for t in (run.tasks or protocol.tasks) for a in ("--task", t)],
                "--root", root, "--base-seed", run.demo_base_seed, "--episodes", protocol.num_demos,
                "--image-size", protocol.image_size, "--horizon", protocol.horizon, "--workers", cfg.workers,
                "--profile", cfg.profile, *run.demo_overrides), self.suite_inputs(run))

    def suite_inputs(self, run: SuiteRun) -> tuple[Any, ...]:
        """What a suite's stages are made of (the stages before them check their own inputs first)."""
        return dataclasses.replace(run, attention_frames=[]), self.cfg.image_size, self.cfg.profile  # the frames shown change no result

    def pretrain_inputs(self, objective: str) -> tuple[Any, ...]:
        cfg = self.cfg
        return cfg.corpus, cfg.pretrain[objective], cfg.pretrain_overrides, cfg.images_per_step, cfg.image_size, cfg.profile

    def proxy_demos(self) -> None:
        """The proxies' own demos: the first `proxies.tasks` tasks of each suite, their own seeds."""
        cfg, runner = self.cfg, self.runner
        if not cfg.proxies.enabled:
            return
        for run in cfg.suites:
            protocol = suite_protocol(cfg, run)
            runner.stage(f"proxy-demos-{run.suite}", lambda run=run, protocol=protocol: runner.stp(
                "demos", "--suite", run.suite, *[a for t in self.proxy_tasks(run) for a in ("--task", t)],
                "--root", self.out / "proxy_demos" / run.suite, "--base-seed", cfg.proxies.base_seed,
                "--episodes", cfg.proxies.episodes, "--image-size", protocol.image_size, "--horizon", protocol.horizon,
                "--workers", cfg.workers, "--profile", cfg.profile, *run.demo_overrides), (self.suite_inputs(run), cfg.proxies))

    def proxy_tasks(self, run: SuiteRun) -> list[str]:
        return list(run.tasks or suite_protocol(self.cfg, run).tasks)[: self.cfg.proxies.tasks]

    def run_bc(self, run: SuiteRun, name: str, encoder: str, folder: Path, overrides: Sequence[str], tasks: Sequence[str],
               seeds: Sequence[int]) -> None:
        """`stp bc` of one encoder on a suite's demos at the benchmark's image size."""
        cfg = self.cfg
        self.runner.stp("bc", "--encoder", encoder, "--name", name, "--demos", self.demo_roots[run.suite], "--suite", run.suite,
                        "--profile", cfg.profile, "--out", folder, "--workers", cfg.workers if cfg.bc_workers is None else cfg.bc_workers,
                        "--no-progress",
                        *_set([*protocol_overrides(cfg, run), *overrides]),
                        *[a for t in tasks for a in ("--task", t)], *[a for s in seeds for a in ("--seed", s)])

    def sizing(self) -> None:
        cfg, sizing_path = self.cfg, self.out / "sizing.json"
        if cfg.sizing.enabled:
            def sizing() -> None:
                results = {}
                for run in cfg.suites:  # the pilot: the floor and the ceiling (the state control), same tasks and seed
                    protocol = suite_protocol(cfg, run)
                    tasks, seeds = list(run.tasks or protocol.tasks)[: cfg.sizing.tasks], list(run.seeds or protocol.seeds)[:1]
                    results[run.suite] = []
                    for name, encoder in ((cfg.baseline, self.random_init), ("state", "state")):
                        folder = self.out / "sizing" / run.suite / name
                        self.run_bc(run, name, encoder, folder, [f"episodes={cfg.sizing.episodes}"], tasks, seeds)
                        results[run.suite].append(folder / "results.jsonl")
                write_text_atomic(sizing_path, json.dumps(size_episodes(cfg, results), indent=2))
            self.runner.stage("sizing", sizing, (cfg.suites, cfg.sizing, self.random_init), rewrites=True)
        self.sized = json.loads(sizing_path.read_text()) if sizing_path.is_file() else {}

    def budget(self, objective: str) -> list[str]:
        """The same images per step for both objectives, at the pixels BC sees."""
        return [f"batch_size={same_images(self.cfg, objective)}", f"data.image_size={self.cfg.image_size}"]

    def pretrain(self) -> None:
        cfg, runner = self.cfg, self.runner
        corpus_data = [a for root in self.corpus_roots for a in ("--data", root)]
        for objective in ("mae", "stp"):
            run_dir = self.out / "pretrain" / objective
            runner.stage(f"pretrain-{objective}", lambda objective=objective, run_dir=run_dir: runner.stp(
                "pretrain", "--config", cfg.pretrain[objective], "--run-dir", run_dir, "--resume", *corpus_data,
                *cfg.pretrain_overrides, *self.budget(objective)), self.pretrain_inputs(objective))
            self.checkpoints[objective] = latest(run_dir)

    def post_pretrain(self) -> None:
        cfg, runner = self.cfg, self.runner
        for run in cfg.suites:
            for objective in ("mae", "stp"):
                run_dir = self.out / "post_pretrain" / run.suite / objective
                data = [a for task in run.tasks or suite_protocol(cfg, run).tasks
                        for a in ("--data", demo_root(self.demo_roots[run.suite], task))]
                runner.stage(f"post-pretrain-{run.suite}-{objective}", lambda objective=objective, run_dir=run_dir, data=data, run=run:
                             runner.stp("post-pretrain", "--init", self.checkpoints[objective], "--config", cfg.post_pretrain[objective],
                                        "--run-dir", run_dir, "--resume", *data, *cfg.pretrain_overrides,
                                        *cfg.post_pretrain_overrides, *run.post_pretrain_overrides, *self.budget(objective)),
                             (self.suite_inputs(run), cfg.post_pretrain[objective], cfg.post_pretrain_overrides))
                self.post[run.suite, objective] = latest(run_dir)

    def positive_control(self) -> None:
        """The supervised positive control of each suite: the benchmark's ViT regressing the privileged state from
        the suite's demo frames (demo seeds only), states zero-padded to the largest of its tasks; the floor's
        architecture (`random_arch`) at the benchmark's pixels."""
        cfg, runner = self.cfg, self.runner
        if not cfg.controls.positive:
            return
        for run in cfg.suites:
            roots = [demo_root(self.demo_roots[run.suite], t) for t in run.tasks or suite_protocol(cfg, run).tasks]
            run_dir = self.out / "pretrain" / "state" / run.suite

            def train(run_dir: Path = run_dir, roots: list[Path] = roots) -> None:
                dim = max(state_size(root) for root in roots)
                runner.stp("pretrain", "--config", cfg.controls.positive, "--run-dir", run_dir, "--resume",
                           *[a for root in roots for a in ("--data", root)], f"data.image_size={cfg.image_size}",
                           f"model.name=state_{cfg.random_arch}", f"model.kwargs.state_dim={dim}", f"data.state_dim={dim}", *cfg.controls.positive_overrides)
            runner.stage(f"positive-control-{run.suite}", train, (self.suite_inputs(run), cfg.controls, cfg.random_arch))
            self.positive[run.suite] = latest(run_dir)

    def maskvit_trunk(self) -> None:
        cfg = self.cfg
        if not cfg.maskvit:
            return
        maskvit_dir = self.out / MASKVIT
        command = cfg.maskvit_config.split("/")[0]  # `stp maskvit` (configs/maskvit/), reached by command name only

        def maskvit_stages() -> None:
            for step in ("videos", "tokenizer", "train"):
                self.runner.stp(command, step, "--config", cfg.maskvit_config, f"run_dir={maskvit_dir}", *cfg.maskvit_overrides)
        self.runner.stage(MASKVIT, maskvit_stages, (cfg.maskvit_config, cfg.maskvit_overrides))
        # the trained model + tokenizer (`stp maskvit train`: maskvit.pipeline.MODEL_FILE; eval/ imports nothing of
        # maskvit/), not the tokenizer.safetensors beside it
        self.maskvit = maskvit_dir / "maskvit.safetensors"

    def encoders(self, suite: str) -> list[tuple[str, Any]]:
        """(name, encoder spec) of every encoder BC evaluates on a suite, the baseline first."""
        encoders = [(self.cfg.baseline, self.random_init), ("mae", self.checkpoints["mae"]), ("stp", self.checkpoints["stp"]),
                    ("mae-post", self.post[suite, "mae"]), ("stp-post", self.post[suite, "stp"])]
        return encoders + ([(MASKVIT, self.maskvit)] if self.maskvit is not None else [])

    def controls(self, suite: str) -> list[tuple[str, Any]]:
        """(name, encoder spec) of the control rows: the positive control, then state and blind."""
        positive = [(POSITIVE, self.positive[suite])] if suite in self.positive else []
        return positive + [(row, row) for row in self.cfg.controls.rows]

    def bc(self) -> None:
        cfg = self.cfg
        for run in cfg.suites:
            protocol = suite_protocol(cfg, run)
            episodes = [f"episodes={self.sized[run.suite]['episodes']}"] if run.suite in self.sized else []
            for name, encoder in self.encoders(run.suite) + self.controls(run.suite):
                folder = self.out / "bc" / run.suite / name
                self.results.append(folder / "results.jsonl")
                self.runner.stage(f"bc-{run.suite}-{name}", lambda run=run, name=name, encoder=encoder, folder=folder, protocol=protocol:
                                  self.run_bc(run, name, str(encoder), folder, episodes, run.tasks or protocol.tasks,
                                              run.seeds or protocol.seeds), (self.suite_inputs(run), str(encoder), episodes))

    def proxy_curves(self) -> None:
        """`stp probe` of random init and every kept pre-training checkpoint of MAE and STP (rows OBJECTIVE@STEP) on
        each suite's proxy demos, before any post-pre-training or rollout -> {out}/proxies/curves_{suite}.json."""
        from stp.train import checkpoints_of

        if self.cfg.proxies.enabled:
            rows = [(self.cfg.baseline, self.random_init)] + [
                (f"{objective}@{int(c.name.split('_')[-1])}", c) for objective in ("mae", "stp")
                for c in checkpoints_of(self.out / "pretrain" / objective)]
            for run in self.cfg.suites:
                self.probe(run, f"proxy-curves-{run.suite}", rows, f"curves_{run.suite}.json",
                           (self.pretrain_inputs("mae"), self.pretrain_inputs("stp")))

    def proxies(self) -> None:
        """`stp probe` of the other encoders BC evaluates and the controls -> {out}/proxies/{suite}.json."""
        if self.cfg.proxies.enabled:
            for run in self.cfg.suites:
                rows = [r for r in self.encoders(run.suite) + self.controls(run.suite) if r[0] not in (self.cfg.baseline, "mae", "stp")]
                self.probe(run, f"proxies-{run.suite}", rows, f"{run.suite}.json", [str(spec) for _, spec in rows])

    def probe(self, run: SuiteRun, stage: str, rows: Sequence[tuple[str, Any]], file: str, inputs: Any) -> None:
        """`stp probe` of `rows` on the suite's proxy demos; it rewrites its JSON, so changed inputs run it again."""
        cfg, runner = self.cfg, self.runner
        runner.stage(stage, lambda: runner.stp(
            "probe", *[a for _, spec in rows for a in ("--encoder", spec)], *[a for name, _ in rows for a in ("--name", name)],
            "--demos", self.out / "proxy_demos" / run.suite, "--suite", run.suite, "--profile", cfg.profile,
            *[a for t in self.proxy_tasks(run) for a in ("--task", t)], *_set(protocol_overrides(cfg, run)),
            "--json", self.out / "proxies" / file), (self.suite_inputs(run), self.cfg.proxies, inputs), rewrites=True)

    def report(self) -> None:
        cfg, runner, results, out = self.cfg, self.runner, self.results, self.out

        def report() -> None:
            for paths, folder, baseline, _ in report_jobs(cfg, results):
                runner.stp("report", *paths, "--out", out / folder, "--baseline", baseline, "--reps", cfg.bootstrap_reps)
        runner.stage("report", report, ([str(p) for p in results], cfg.bootstrap_reps), rewrites=True)

    def attention(self) -> None:
        cfg = self.cfg
        for run in cfg.suites:
            protocol = suite_protocol(cfg, run)
            task = (run.tasks or protocol.tasks)[0]
            labels = [name for name, _ in self.encoders(run.suite) if name != MASKVIT]
            specs = [spec for name, spec in self.encoders(run.suite) if name != MASKVIT]
            self.runner.stage(f"attention-{run.suite}", lambda run=run, task=task, labels=labels, specs=specs, protocol=protocol:
                              self.runner.stp(
                "attention", *[a for s in specs for a in ("--encoder", s)], "--labels", *labels,
                "--dataset", demo_root(self.demo_roots[run.suite], task), "--camera", f"observation.images.{protocol.cameras[0]}",
                "--frames", *run.attention_frames, "--encoder-image-size", cfg.image_size, "--out", self.out / "attention" / run.suite),
                (self.suite_inputs(run), specs), rewrites=True)
