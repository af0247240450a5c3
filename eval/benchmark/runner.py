"""Stages run once: each stage's commands and wall time go to {out}/stages.jsonl as it ends; a rerun skips them."""

from __future__ import annotations

import shlex
import time
from pathlib import Path
from typing import Any, Callable

from eval.benchmark.config import BenchmarkConfig
from stp.io import append_jsonl, read_jsonl


STAGE_LOG = "stages.jsonl"


class Runner:
    """Runs named stages once; each stage's commands and wall time go to {out}/stages.jsonl as it ends."""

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

    def stage(self, name: str, body: Callable[[], Any]) -> None:
        done = self.done().get(name)
        if done is not None:
            print(f"[benchmark] {name}: done ({done['seconds']:.0f} s), skipped", flush=True)
            return
        print(f"\n[benchmark] {name}", flush=True)
        self.commands = []
        start, started = time.perf_counter(), time.strftime("%Y-%m-%dT%H:%M:%S%z")
        body()
        append_jsonl(self.log_path, {"stage": name, "commands": self.commands, "seconds": time.perf_counter() - start,
                                     "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
