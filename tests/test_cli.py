"""The `stp` command itself: subcommands from entry points, one config convention, and a user's
mistake as one `error:` line (a traceback only with --debug / STP_DEBUG=1)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from stp.cli import main
from stp.config import load_config
from stp.registry import entry_point_names

ROOT = Path(__file__).resolve().parents[1]


def stp(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """The real command line, in a fresh interpreter."""
    return subprocess.run([sys.executable, "-m", "stp.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=300)


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]  # log lines may come first
    errors = [line for line in lines if line.startswith("error: ")]
    assert errors == lines[-1:] and "Traceback" not in result.stderr, result.stderr
    for fragment in fragments:
        assert fragment in errors[0], (fragment, errors[0])


def test_commands_come_from_entry_points():
    names = set(entry_point_names("stp.commands"))
    assert {"pretrain", "post-pretrain", "demos", "bc", "report", "attention", "experts", "maskvit", "demo"} <= names
    result = stp("--help")
    assert result.returncode == 0 and all(name in result.stdout for name in names)


def test_unknown_config_key(tmp_path):
    assert_one_line_error(stp("pretrain", f"run_dir={tmp_path}", "max_stepz=3"), "unknown key(s) max_stepz", "TrainConfig")


def test_wrong_type(tmp_path):
    result = stp("bc", "--encoder", "random:vit_tiny_patch16", "--demos", str(tmp_path), "workers=two")
    assert_one_line_error(result, "'workers'", "'two'", "expected int")


def test_missing_data_path(tmp_path):
    result = stp("bc", "--encoder", "random:vit_tiny_patch16", "--demos", str(tmp_path / "nowhere"), "--task", "reach",
                 "--out", str(tmp_path / "run"), "--no-progress")
    assert_one_line_error(result, "no demo dataset for task 'reach'", str(tmp_path / "nowhere"))
    result = stp("pretrain", "--data", str(tmp_path / "no_videos"), f"run_dir={tmp_path / 'pre'}", "max_steps=1")
    assert_one_line_error(result, str(tmp_path / "no_videos"))


def test_truncated_checkpoint_and_debug_traceback(tmp_path):
    good = tmp_path / "good.pth"
    torch.save({"model": {"cls_token": torch.zeros(1, 1, 192), "pos_embed": torch.zeros(1, 5, 192)}}, good)
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(good.read_bytes()[:300])
    args = ("bc", "--encoder", str(truncated), "--demos", str(tmp_path), "--out", str(tmp_path / "run"), "--no-progress")
    assert_one_line_error(stp(*args), str(truncated), "truncated or corrupt")
    for result in (stp("--debug", *args), stp(*args, env={"STP_DEBUG": "1"})):
        assert result.returncode != 0 and "Traceback" in result.stderr and "CheckpointError" in result.stderr


def test_bugs_keep_their_traceback(monkeypatch):
    """Only the project's error types become one line; anything else is a bug and propagates."""
    import eval.bc

    def broken(config):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(eval.bc, "run_bc", broken)
    with pytest.raises(ZeroDivisionError):
        main(["bc", "--encoder", "random:vit_tiny_patch16", "--demos", "x"])


def test_flags_are_shortcuts_for_config_keys(tmp_path):
    """`--task a --task b --no-progress` and `tasks=[a, b] progress=false` load the same typed config."""
    from eval.bc import SHORTCUTS, BCConfig
    from stp.config import add_config_arguments, config_from_args
    import argparse

    parser = argparse.ArgumentParser()
    add_config_arguments(parser, "bc/default", SHORTCUTS)
    flags = config_from_args(BCConfig, parser.parse_args(
        ["--encoder", "random:vit_tiny_patch16:64", "--demos", "d", "--task", "reach", "--task", "hammer", "--seed", "3",
         "--set", "episodes=2", "--no-progress", "--finetune", "--name", "123"]))
    keys = load_config(BCConfig, "bc/default", ["encoder=random:vit_tiny_patch16:64", "demos=d", "tasks=[reach, hammer]",
                                                "seeds=[3]", "protocol_overrides=[episodes=2]", "progress=false",
                                                "finetune=true", "name='123'"])
    assert flags == keys and flags.tasks == ("reach", "hammer") and flags.name == "123" and not flags.progress
    explicit = config_from_args(BCConfig, parser.parse_args(["--encoder", "a", "--demos", "d", "--workers", "3", "workers=1"]))
    assert explicit.workers == 1  # key=value wins over the flag
