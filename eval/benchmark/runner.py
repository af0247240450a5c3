"""Stages run once: each stage's commands, inputs and wall time go to {out}/stages.jsonl as it ends; a rerun skips
the stages recorded there with the same inputs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shlex
import time
from pathlib import Path
from typing import Any, Callable

from eval.benchmark.config import BenchmarkConfig
from stp.errors import DataError
from stp.io import append_jsonl, read_jsonl


STAGE_LOG = "stages.jsonl"


def digest(inputs: Any) -> str:
    """A short hash of a stage's inputs (config dataclasses, lists, strings) as canonical JSON."""
    def plain(value: Any) -> Any:
        return dataclasses.asdict(value) if dataclasses.is_dataclass(value) else str(value)
    return hashlib.sha256(json.dumps(inputs, sort_keys=True, default=plain).encode()).hexdigest()[:16]


class Runner:
    """Runs named stages once; each stage's commands, inputs and wall time go to {out}/stages.jsonl as it ends."""

    def __init__(self, cfg: BenchmarkConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.log_path = self.out / STAGE_LOG
        self.commands: list[str] = []

    def done(self) -> dict[str, dict[str, Any]]:
        return {r["stage"]: r for r in read_jsonl(self.log_path)}  # none yet: no file, no records

    def stp(self, *argv: Any) -> None:
        """One `stp` command, in this process; a failure stops the benchmark with its exit status."""
        from stp.cli import main

        argv = [str(a) for a in argv]
        self.commands.append("stp " + shlex.join(argv))
        print(f"$ stp {shlex.join(argv)}", flush=True)
        status = main(argv)
        if status:
            raise RuntimeError(f"`stp {shlex.join(argv)}` exited with status {status}")

    def stage(self, name: str, body: Callable[[], Any], inputs: Any = None, rewrites: bool = False) -> None:
        """Run `body` unless {out}/stages.jsonl records `name` with the same `inputs` (the config parts its commands
        are made of). A recorded stage whose inputs changed is run again when it `rewrites` its outputs (reports,
        pages, probes); otherwise its outputs would mix old and new runs (results appended, training resumed), so
        the benchmark stops and says so. Records without inputs (written before they were kept) count as the same."""
        done = self.done().get(name)
        key = digest(inputs)
        if done is not None and done.get("inputs", key) != key and not rewrites:
            raise DataError(f"{self.log_path}: stage {name} was run with other inputs than this config gives "
                            f"({done['inputs']} != {key}); its outputs would mix both: give another out= or remove "
                            f"that stage's outputs and its line")
        if done is not None and done.get("inputs", key) == key:
            print(f"[benchmark] {name}: done ({done['seconds']:.0f} s), skipped", flush=True)
            return
        print(f"\n[benchmark] {name}", flush=True)
        self.commands = []
        start, started = time.perf_counter(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
        body()
        append_jsonl(self.log_path, {"stage": name, "commands": self.commands, "inputs": key, "seconds": time.perf_counter() - start,
                                     "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
