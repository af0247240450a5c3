"""`stp sweep`: every (encoder, task, seed) `stp bc` run as a submitit job, then `stp report` over them.

The sweep (configs/sweep/default.yaml, a `SweepConfig`) names encoders (a spec as `stp bc --encoder`
takes it, a name, the format's options), the suite / profile / protocol overrides, tasks and seeds
(default: the protocol's) and an executor: `local` (submitit's LocalExecutor: jobs are processes on
this machine, at most `local.parallel` at once) or `slurm` (one array per sweep; partition, time,
GPUs, CPUs, memory, ... under `slurm:`). Each run is one `stp bc` folder,
`{out}/runs/{encoder}/{task}/seed{seed}/` (results.jsonl, bc.log, policies/, videos/), and all share
one embedding cache (`cache_dir`, default $STP_CACHE/embeddings; writes are atomic, so jobs that
embed the same demos at once only repeat work). A run whose results.jsonl already holds its final
record under the same protocol is not submitted again, so rerunning the command resumes a sweep
(stp bc itself also skips a complete run). When every job has ended, the report of all complete
runs is written to `{out}/report/` (report.md, best.png, last.png); submitit's logs are in
`{out}/submitit/`.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from eval.bc import SHORTCUTS as BC_SHORTCUTS
from eval.bc import BCConfig, load_protocol, protocol_record, run_bc
from eval.suites.base import get_suite
from eval.records import load_records
from stp.config import Shortcut, add_config_arguments, config_from_args, save_config
from stp.errors import ConfigError

log = logging.getLogger("stp.sweep")


@dataclass
class SweepEncoder:
    spec: str  # checkpoint path, FORMAT:PATH or random:<arch>[:<image_size>] (docs/encoders.md)
    name: str = ""  # the name in results and folders (default: from the spec)
    options: dict[str, Any] = field(default_factory=dict)  # the format's options, e.g. {model: ..., pool: mean}


@dataclass
class LocalConfig:
    parallel: int = 1  # jobs running at once on this machine
    threads: int = 0  # torch threads per job (0: torch's default, all cores; set cores / parallel to avoid oversubscription)
    timeout_min: int = 600  # per-job time limit, minutes


@dataclass
class SlurmConfig:
    """submitit.SlurmExecutor parameters (sbatch options)."""

    partition: str = ""  # SLURM partition (--partition)
    time_min: int = 240  # --time, minutes
    gpus_per_node: int = 1  # GPUs per job
    cpus_per_task: int = 10  # CPU cores per job
    mem_gb: int = 64  # memory per job, GB
    account: str = ""  # SLURM account (--account), if your cluster needs one
    qos: str = ""  # SLURM quality of service (--qos)
    constraint: str = ""  # SLURM node constraint (--constraint), e.g. volta32gb
    array_parallelism: int = 64  # jobs of the array running at once
    setup: tuple[str, ...] = ()  # shell lines before each job, e.g. ["source .venv/bin/activate"]
    additional_parameters: dict[str, str] = field(default_factory=dict)  # other sbatch options, e.g. {exclude: node12}


@dataclass
class SweepConfig:
    """What `stp sweep` runs (configs/sweep/default.yaml + overrides); saved as {out}/sweep.yaml."""

    encoders: list[SweepEncoder]  # [{spec (as stp bc --encoder), name, options}]
    demos: str  # as `stp bc --demos`: a LeRobot dataset, or a folder of them per task
    out: str = "runs/sweep"  # sweep folder: runs/, submitit/, report/
    suite: str = "metaworld"  # metaworld | dmcontrol | kitchen (or a registered suite)
    profile: str = "cpu"  # protocol configs/suites/{suite}/{profile}.yaml: cpu or gpu
    protocol_overrides: tuple[str, ...] = ()  # SuiteProtocol key=value for every run
    tasks: tuple[str, ...] = ()  # default: the protocol's
    seeds: tuple[int, ...] = ()  # default: the protocol's
    videos: int = 0  # stp bc's videos: k
    workers: int = 2  # env worker processes per run
    device: str = "auto"  # auto (CUDA if available) | cpu | cuda[:N]
    cache_dir: str = ""  # the shared embedding cache (default $STP_CACHE/embeddings, which jobs inherit)
    executor: str = "local"  # local | slurm
    local: LocalConfig = field(default_factory=LocalConfig)
    slurm: SlurmConfig = field(default_factory=SlurmConfig)
    poll_s: float = 5.0  # how often the driver checks the jobs

    def validate(self) -> None:
        if self.executor not in ("local", "slurm"):
            raise ConfigError(f"executor={self.executor!r}: expected local or slurm")
        if not self.encoders:
            raise ConfigError("encoders: the sweep needs at least one encoder (spec, name, options)")
        if self.executor == "slurm" and not self.slurm.partition:
            raise ConfigError("slurm.partition: required with executor=slurm")
        names = [encoder_name(e) for e in self.encoders]
        if len(set(names)) != len(names):
            raise ConfigError(f"encoders: names {names} repeat; give each a distinct name")


def encoder_name(encoder: SweepEncoder) -> str:
    """The encoder's name, safe as a folder name."""
    name = encoder.name or Path(encoder.spec.rpartition(":")[2] or encoder.spec).stem or encoder.spec
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)


def run_configs(config: SweepConfig) -> list[BCConfig]:
    """One single-(task, seed) BCConfig per run of the sweep, in (encoder, task, seed) order."""
    first = BCConfig(encoder="", demos=config.demos, suite=config.suite, profile=config.profile,
                     protocol_overrides=tuple(config.protocol_overrides))
    protocol = load_protocol(first)
    tasks = list(config.tasks or protocol.tasks)
    get_suite(config.suite).check_tasks(tasks)
    seeds = [int(s) for s in (config.seeds or protocol.seeds)]
    runs = []
    for encoder in config.encoders:
        name = encoder_name(encoder)
        for task in tasks:
            for seed in seeds:
                out = Path(config.out) / "runs" / name / task / f"seed{seed}"
                runs.append(replace(first, encoder=encoder.spec, name=encoder.name or name, encoder_options=dict(encoder.options),
                                    out=str(out), tasks=(task,), seeds=(seed,), videos=config.videos, workers=config.workers,
                                    device=config.device, cache_dir=config.cache_dir, progress=False))
    return runs


def is_complete(run: BCConfig, protocol: dict[str, Any]) -> bool:
    """The run's results.jsonl holds its final record under this protocol (cheap: no encoder is loaded)."""
    return any(r.final and r.task == run.tasks[0] and r.seed == run.seeds[0] and r.protocol == protocol
               for r in load_records(Path(run.out) / "results.jsonl"))


def run_job(run: BCConfig, threads: int = 0) -> int:
    """One job: `stp bc` of one (encoder, task, seed); the number of new records."""
    if threads > 0:
        import torch

        torch.set_num_threads(threads)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    return len(run_bc(run))


def make_executor(config: SweepConfig):
    import submitit

    folder = Path(config.out) / "submitit" / "%j"  # one folder per job (SLURM)
    if config.executor == "local":
        # Local jobs share one existing folder (their files are named by job id): with "%j" the job's own folder
        # is made only after the process starts, and a fast start failed to open its log there (seen in CI).
        folder = folder.parent
        folder.mkdir(parents=True, exist_ok=True)
        executor = submitit.LocalExecutor(folder=folder)
        executor.update_parameters(timeout_min=config.local.timeout_min)
        return executor
    executor = submitit.SlurmExecutor(folder=folder)
    executor.update_parameters(**slurm_parameters(config.slurm))
    return executor


def slurm_parameters(s: SlurmConfig) -> dict[str, Any]:
    """The SlurmConfig as submitit.SlurmExecutor parameters (each becomes an #SBATCH line)."""
    optional = {key: value for key, value in (("account", s.account), ("qos", s.qos), ("constraint", s.constraint)) if value}
    return dict(partition=s.partition, time=s.time_min, gpus_per_node=s.gpus_per_node, cpus_per_task=s.cpus_per_task,
                mem=f"{s.mem_gb}GB", array_parallelism=s.array_parallelism, setup=list(s.setup),
                additional_parameters=dict(s.additional_parameters), job_name="stp-sweep", **optional)


def submit(executor, runs: list[BCConfig], config: SweepConfig) -> list[tuple[BCConfig, Any]]:
    """Submit the runs (SLURM: one array; local: `local.parallel` at a time) and wait for all of them."""
    if config.executor == "slurm":
        with executor.batch():
            jobs = [executor.submit(run_job, run) for run in runs]
        log.info("sweep: submitted %d runs as SLURM array %s", len(jobs), jobs[0].job_id.split("_")[0] if jobs else "-")
        pairs = list(zip(runs, jobs))
        _wait([job for _, job in pairs], config.poll_s)
        return pairs
    pairs, queue = [], list(runs)
    while queue or any(not job.done() for _, job in pairs):
        while queue and sum(not job.done() for _, job in pairs) < max(1, config.local.parallel):
            run = queue.pop(0)
            pairs.append((run, executor.submit(run_job, run, config.local.threads)))
            log.info("sweep: %s %s seed %d -> job %s", run.name, run.tasks[0], run.seeds[0], pairs[-1][1].job_id)
        time.sleep(config.poll_s if any(not job.done() for _, job in pairs) else 0)
    return pairs


def _wait(jobs: list[Any], poll_s: float) -> None:
    while not all(job.done() for job in jobs):
        time.sleep(poll_s)


def run_sweep(config: SweepConfig) -> dict[str, Any]:
    """Submit every pending run, wait, and write the report; returns {"submitted", "skipped", "failed", "report"}."""
    from eval.report import write_report

    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    save_config(config, out / "sweep.yaml")
    runs = run_configs(config)
    protocol = protocol_record(load_protocol(runs[0]))
    pending = [run for run in runs if not is_complete(run, protocol)]
    log.info("sweep: %d runs, %d complete, %d to submit (%s executor)", len(runs), len(runs) - len(pending), len(pending), config.executor)
    failed = []
    if pending:
        for run, job in submit(make_executor(config), pending, config):
            try:
                job.result()
            except Exception as error:  # the job's traceback is in its submitit log
                failed.append(f"{run.out} (job {job.job_id}: {job_error(error)}; log {job.paths.stderr})")
    complete = [run.out for run in runs if is_complete(run, protocol)]
    report = None
    if complete:
        write_report(complete, out / "report")
        report = str(out / "report" / "report.md")
    return {"runs": len(runs), "submitted": len(pending), "skipped": len(runs) - len(pending), "failed": failed,
            "complete": len(complete), "report": report}


def job_error(error: Exception) -> str:
    """The failed job's own exception line: submitit wraps its traceback between dashed lines, then log paths."""
    text = str(error).strip()
    parts = text.split("-" * 22)
    trace = parts[1] if len(parts) >= 3 else text
    lines = [line.strip() for line in trace.strip().splitlines() if line.strip()]
    return lines[-1] if lines else type(error).__name__


SHORTCUTS = (  # stp bc's flags for the keys a sweep shares with it, plus its own
    *(s for s in BC_SHORTCUTS if s.key in ("demos", "suite", "profile", "tasks", "seeds", "protocol_overrides", "videos", "workers")),
    Shortcut("--out", "out", "sweep folder: runs/, submitit/, report/"),
    Shortcut("--executor", "executor", "local | slurm"),
)


STP_COMMANDS = {"sweep": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """Run stp bc for every (encoder, task, seed) through submitit (local or SLURM), then stp report."""
    add_config_arguments(parser, "sweep/default", SHORTCUTS, "executor=slurm slurm.partition=gpu --demos demos/metaworld", cls=SweepConfig)
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    summary = run_sweep(config_from_args(SweepConfig, args))
    print(f"sweep: {summary['runs']} runs, {summary['skipped']} already complete, {summary['submitted']} submitted, "
          f"{len(summary['failed'])} failed, {summary['complete']} complete")
    for line in summary["failed"]:
        print(f"failed: {line}")
    if summary["report"]:
        print(f"report: {summary['report']}")
    return 1 if summary["failed"] else 0
