"""`stp demo` (what `make demo` runs): the default pipeline on the embedded data, end to end.

    default corpus (MetaWorld videos of non-evaluation tasks; built once, cached)
      -> pre-train a tiny STP encoder (configs/pretrain/cpu_stp.yaml)
      -> expert demos of one MetaWorld evaluation task (LeRobot dataset)
      -> frozen-encoder BC + seeded evaluation, for the STP encoder and a random-init encoder
      -> results JSONL -> Markdown table + PNG bar chart

Every stage writes into the run folder and is skipped when its output is already complete,
so an interrupted `make demo` continues where it stopped. Configured by configs/pipeline/demo.yaml.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Sequence

log = logging.getLogger("stp.pipeline")


@dataclass
class PipelineConfig:
    out: str = "runs/demo"  # run folder: pretrain/, demos/, bc/, report/
    suite: str = "metaworld"  # suite of the BC task
    task: str = "button-press-topdown"  # the one BC task
    profile: str = "cpu"  # protocol configs/suites/{suite}/{profile}.yaml
    pretrain_config: str = "pretrain/cpu_stp"  # the pre-training config
    pretrain_overrides: list[str] = field(default_factory=list)  # its key=value overrides
    random_arch: str = "vit_tiny_patch16"  # architecture of the random-init floor
    demo_base_seed: int | None = None  # default: the protocol's (far from every evaluation seed)
    protocol_overrides: list[str] = field(default_factory=list)  # SuiteProtocol key=value, for demos and BC
    pretrain_data: list[str] = field(default_factory=list)  # pre-train on these sources instead of the corpus
    seeds: list[int] = field(default_factory=list)  # default: the protocol's
    workers: int = 2  # worker processes for demos and rollouts
    progress: bool = True  # progress bars (never when the output is not a terminal)


EXPECTED = "pipeline/demo_expected.json"  # the documented tables per precision (README.md quotes them)
# Settings that change the printed table; the documented tables are for their defaults (out does not matter).
_TABLE_SETTINGS = tuple(f.name for f in fields(PipelineConfig) if f.name != "out")


def demo_means(records: Sequence[Any], task: str) -> dict[str, dict[str, float]]:
    """{encoder name: {"best", "last"}}: success at the last step, mean over the runs (seeds) of the max over a
    run's evaluations and of its final one (every run has the same episodes, so this is the mean over episodes).
    `records`: BCRecords (eval/records.py) or their JSON objects."""
    from eval.report import collect_runs

    values: dict[str, dict[str, list[float]]] = {}
    for run in collect_runs(records)[0]:  # complete runs, a rerun's records replacing the first's
        if run.task == task:
            cell = values.setdefault(run.name, {"best": [], "last": []})
            cell["best"].append(run.score("best"))
            cell["last"].append(run.score("last"))
    return {name: {key: sum(v) / len(v) for key, v in cell.items()} for name, cell in values.items()}


def compare_with_documented(means: dict[str, dict[str, float]], precision: str, expected: dict) -> tuple[bool, str]:
    """(whether the demo's means equal the documented table's for `precision`, a line saying so)."""
    table = expected["tables"].get(precision)
    if table is None:
        return False, f"no documented table for precision {precision} (documented: {', '.join(expected['tables'])})"
    ours = {name: {key: f"{value:.1f}" for key, value in cell.items()} for name, cell in means.items()}
    if "stp-tiny" in means and "random-init" in means:
        ours["paired"] = {key: f"{means['stp-tiny'][key] - means['random-init'][key]:+.1f}" for key in ("best", "last")}
    documented = {**table["rows"], "paired": table["paired"]}
    differences = [f"{name} {key} {ours.get(name, {}).get(key, 'missing')} (documented {cell.split()[0]})"
                   for name, cells in documented.items() for key, cell in cells.items()
                   if ours.get(name, {}).get(key) != cell.split()[0]]
    source = f"the documented {precision} table ({table['date']}, {table['machine']})"
    if differences:
        return False, f"differs from {source}: {'; '.join(differences)}"
    summary = ", ".join(f"{name} {cells['best']} / {cells['last']}" for name, cells in ours.items())
    return True, f"matches {source} (best / last means): {summary}"


def _stage(number: int, text: str) -> None:
    print(f"\n[{number}/5] {text}", flush=True)


def run_pipeline(cfg: PipelineConfig) -> str:
    """The five stages (each resumes what a previous run finished); the report's Markdown."""
    from eval.bc import run_bc
    from eval.report import write_report
    from eval.records import load_records
    from stp.io import writable_folder

    out = writable_folder(cfg.out, "out")
    start = time.time()
    checkpoint = pretrain_stage(cfg, out)
    results, demos = out / "bc", out / "demos" / cfg.task
    _stage(3, f"expert demonstrations for {cfg.suite} {cfg.task}")
    demos_stage(cfg, demos)
    for stage, (encoder, name) in enumerate([(str(checkpoint), "stp-tiny"), (f"random:{cfg.random_arch}", "random-init")], start=4):
        _stage(stage, f"behaviour cloning on the frozen {name} encoder, seeded evaluation")
        run_bc(bc_config(cfg, demos, results, encoder, name))

    table = write_report([results / "results.jsonl"], out / "report", baseline="random-init")  # paired: same episode seeds
    print("\n" + table)
    print(f"\nreport: {out / 'report'}  (Markdown tables and PNG bar charts)")
    print(precision_line(cfg, load_records(results / "results.jsonl")))
    print(f"total time: {(time.time() - start) / 60:.1f} min")
    return table


def bc_config(cfg: PipelineConfig, demos: Path, results: Path, encoder: str, name: str) -> Any:
    """The BCConfig of one encoder's `stp bc` on the pipeline's task."""
    from eval.bc import BCConfig

    return BCConfig(encoder=encoder, demos=str(demos), out=str(results), suite=cfg.suite, profile=cfg.profile,
                    protocol_overrides=tuple(cfg.protocol_overrides), tasks=(cfg.task,), seeds=tuple(cfg.seeds), name=name,
                    workers=cfg.workers, progress=cfg.progress)


def pretrain_stage(cfg: PipelineConfig, out: Path) -> Path:
    """Stages 1-2: the pre-training data (the default corpus unless given) and the tiny STP encoder's checkpoint."""
    from eval.corpus import ensure_corpus
    from stp.config import load_config
    from stp.data import SourceConfig
    from stp.pretrain import run_training, source_from_argument
    from stp.train import TrainConfig, latest_checkpoint

    if cfg.pretrain_data:
        _stage(1, f"pre-training data given: {cfg.pretrain_data} (the default corpus is not needed)")
        sources = [source_from_argument(text) for text in cfg.pretrain_data]
    else:
        _stage(1, "default video corpus (MetaWorld tasks other than the five evaluation tasks)")
        corpus = ensure_corpus(workers=cfg.workers)
        print(f"corpus: {corpus}")
        sources = [SourceConfig(kind="lerobot", path=str(corpus))]

    _stage(2, f"pre-training a tiny STP encoder ({cfg.pretrain_config})")
    train_cfg = load_config(TrainConfig, cfg.pretrain_config, [f"run_dir={out / 'pretrain'}", *cfg.pretrain_overrides])
    train_cfg.data.sources = sources
    train_cfg.progress = train_cfg.progress and cfg.progress
    done = latest_checkpoint(Path(train_cfg.run_dir))
    target = train_cfg.max_steps
    if done is not None and target is not None and done.name == f"step_{target:08d}":
        checkpoint = done
        print(f"already trained: {checkpoint}")
    else:
        checkpoint = run_training(train_cfg, resume=True)
    print(f"encoder checkpoint: {checkpoint} (previews in {out / 'pretrain' / 'previews'})")
    return checkpoint


def demos_stage(cfg: PipelineConfig, demos: Path) -> None:
    """Stage 3: the task's expert demos under the BC protocol's settings (kept when already collected)."""
    from eval.bc import load_protocol
    from eval.collect import collect_demos
    from stp.data.lerobot import is_dataset

    protocol = load_protocol(bc_config(cfg, demos, demos, "", ""))
    if not is_dataset(demos):
        base_seed = protocol.demo_base_seed if cfg.demo_base_seed is None else cfg.demo_base_seed
        summary = collect_demos(cfg.suite, cfg.task, demos, num_episodes=protocol.num_demos, base_seed=base_seed,
                                cameras=protocol.cameras, image_size=protocol.image_size, render=protocol.render,
                                horizon=protocol.horizon, workers=cfg.workers, profile=cfg.profile, progress=cfg.progress)
        print(f"demos: {summary}")
    print(f"demos: {demos}")


def precision_line(cfg: PipelineConfig, records: Sequence[Any]) -> str:
    """The precision the demo's frozen encoders ran at (pre-training resolves `amp: auto` alike) and whether
    its table matches the documented one for that precision."""
    from stp.config import CONFIG_ROOT
    from stp.precision import describe_device

    precisions = sorted({r.encoder.get("precision", "fp32") for r in records if r.task == cfg.task})
    precision = precisions[0] if len(precisions) == 1 else "mixed"
    line = f"precision: {', '.join(precisions)} (amp auto on {describe_device('cpu')})"
    if any(getattr(cfg, name) != getattr(PipelineConfig(), name) for name in _TABLE_SETTINGS):
        return f"{line}; settings other than the defaults: no documented table to compare with"
    expected = json.loads((CONFIG_ROOT / EXPECTED).read_text())
    return f"{line}; {compare_with_documented(demo_means(records, cfg.task), precision, expected)[1]}"


def _main(args: argparse.Namespace) -> int:
    from stp.config import config_from_args

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    run_pipeline(config_from_args(PipelineConfig, args))
    return 0


STP_COMMANDS = {"demo": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """The default pipeline: corpus -> tiny STP -> demos -> BC vs random init -> table."""
    from stp.config import Shortcut, add_config_arguments

    add_config_arguments(parser, "pipeline/demo", [Shortcut("--no-progress", "progress", "no progress bars", "false")],
                         example="task=drawer-open out=runs/demo2", cls=PipelineConfig)
    parser.set_defaults(func=_main)
