"""Every command in the README's code blocks runs, in README order, at a tiny size: the commands themselves
with size overrides appended (later `key=value` and flags win), in a scratch folder, so an example that
stops working fails here. `stp` commands run through the CLI's main in this process (an interpreter start
per command was half this test's time; tests/test_packaging.py runs the installed `stp` script), torchrun
as its own processes. Placeholders become files this test makes: `~/videos` toy videos, the EgoClip
manifest a tiny one, `my_checkpoint.pth` an MAE-layout .pth. A SLURM command is resolved and validated
(`--print-config`): there is no cluster here; tests/test_launch.py checks its sbatch file and runs the
launcher's requeue path under the local executor."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from test_data import write_egoclip
from conftest import write_toy_video

ROOT = Path(__file__).resolve().parents[1]

# Commands another part of CI runs: make setup is CI's own first step (.ci/run -> make test -> setup).
COVERED = {
    "make setup": ".ci/run (make test depends on setup)",
    "source .venv/bin/activate": ".ci/run (the venv make setup makes)",
    "pip wheel --no-deps -w dist .": "tests/test_packaging.py::test_wheel_installed_outside_the_checkout_runs_pretrain",
    "pip install dist/stp_toolkit-0.1.0-py3-none-any.whl -c .ci/constraints.txt":
        "tests/test_packaging.py::test_wheel_installed_outside_the_checkout_runs_pretrain",
}
PRETRAIN = ["max_steps=2", "batch_size=2", "effective_batch_size=null", "data.image_size=32", "data.num_workers=0",
            "data.sampling=fixed", "data.frame_interval=2", "data.frames_per_sample=2", "checkpoint_every=1", "log_every=1",
            "preview_every=1", "model.kwargs.depth=2", "model.kwargs.decoder_depth=1", "optim.warmup_steps=1", "amp=none",
            "--no-progress"]
DEMOS = ["--episodes", "2", "--horizon", "60", "--image-size", "64", "--keep-failed", "--workers", "1", "--no-progress"]
# BC: two epochs, evaluated once (after the last), on two 30-step episodes; the runs still resume, report and compare.
BC = [*(a for kv in ("image_size=64", "encoder_image_size=64", "num_demos=2", "horizon=30", "bc_epochs=2", "bc_eval_every=2",
                     "episodes=2", "bc_batch_size=32") for a in ("--set", kv)), "--seed", "100", "--workers", "1", "--no-progress"]
MASKVIT = ["run_dir=runs/maskvit", "videos.episodes=4", "videos.frames=3", "videos.image_size=16", "held_out_episodes=2",
           "tokenizer.image_size=16", "tokenizer.channels=[8,16]", "tokenizer.latent_dim=16", "tokenizer.codebook_size=32",
           "tokenizer.codebook_dim=8", "tokenizer_train.max_steps=4", "tokenizer_train.batch_size=6", "model.codebook_size=32",
           "model.frames=3", "model.grid=8", "model.embed_dim=16", "model.depth=1", "model.num_heads=2",
           "model.spatial_window=[1,8,8]", "model.spatiotemporal_window=[3,4,4]", "train.batch_size=2", "train.max_steps=2",
           "train.checkpoint_every=2", "decode.steps=2", "plan.horizon=2", "plan.samples=4", "plan.iterations=1",
           "plan.episode_steps=2", "plan.replan_every=2", "plan.decode_steps=2", "plan.episodes=1"]
DEMO_PIPELINE = ["out=runs/demo", "workers=1",
                 "pretrain_overrides=[max_steps=2, batch_size=2, data.image_size=32, data.num_workers=0, model.kwargs.depth=2]",
                 "protocol_overrides=[image_size=64, encoder_image_size=64, num_demos=2, horizon=60, bc_epochs=2,"
                 " bc_eval_every=2, episodes=2, bc_batch_size=32]", "seeds=[100]"]


def readme_commands() -> list[str]:
    """The command lines of the README's shell code blocks, continuation lines joined, comments dropped."""
    commands, block, language = [], None, ""
    for line in (ROOT / "README.md").read_text().splitlines():
        if line.startswith("```"):
            block, language = (None, "") if block is not None else ([], line[3:].strip())
            continue
        if block is None or language not in ("", "sh", "bash"):
            continue
        line = re.sub(r"\s+#\s.*$", "", line).strip()
        if not line or line.startswith("#"):
            continue
        if commands and commands[-1].endswith("\\"):
            commands[-1] = commands[-1][:-1].rstrip() + " " + line
        else:
            commands.append(line)
    return commands


def tiny(command: str, placeholders: dict[str, str]) -> list[str] | None:
    """The argv that runs `command` at a tiny size here (None: covered elsewhere, see COVERED)."""
    if command in COVERED:
        return None
    for text, replacement in placeholders.items():
        command = command.replace(text, replacement)
    argv = shlex.split(command)
    if argv[:2] == ["make", "demo"]:
        return [sys.executable, "-m", "stp.cli", "demo", *DEMO_PIPELINE]
    if argv[0] == "torchrun":
        nproc = argv.index("--nproc_per_node")
        argv[nproc + 1] = "2"  # two gloo processes on the CPU
        argv = [sys.executable, "-m", "torch.distributed.run", "--standalone", *argv[1:]]
        return [*argv, *PRETRAIN]
    assert argv[0] == "stp", f"README command {command!r}: no tiny form in tests/test_readme.py"
    argv = [sys.executable, "-m", "stp.cli", *argv[1:]]
    command_name = argv[3]
    if command_name in ("pretrain", "post-pretrain"):
        argv += PRETRAIN
    elif command_name == "demos":
        argv += DEMOS + ([] if "--task" in argv else ["--task", "button-press-topdown"])
    elif command_name == "bc":
        argv += BC + ([] if "--task" in argv else ["--task", "button-press-topdown"])
    elif command_name == "maskvit":
        argv += MASKVIT
    elif command_name not in ("report", "sweep"):
        raise AssertionError(f"README command {command!r}: no tiny form in tests/test_readme.py")
    if any(a.startswith(("launch.executor=slurm", "executor=slurm")) for a in argv):
        argv.append("--print-config")  # no cluster here: resolve and validate it
    return argv


def run_stp(argv: list[str], cwd: Path, env: dict[str, str], monkeypatch, capfd) -> tuple[int, str]:
    """`stp ARGV` through stp.cli.main in this process, in `cwd` with `env`; (exit code, stderr). The process
    state a command may change (thread count, root log handlers) is restored after it."""
    import logging

    from stp.cli import main

    threads, handlers = torch.get_num_threads(), list(logging.getLogger().handlers)
    with monkeypatch.context() as patch:
        patch.chdir(cwd)
        for key, value in env.items():
            if os.environ.get(key) != value:
                patch.setenv(key, value)
        try:
            code = main(argv)
        except SystemExit as exit_:  # argparse's errors
            code = exit_.code if isinstance(exit_.code, int) else 1
        finally:
            torch.set_num_threads(threads)
            logging.getLogger().handlers[:] = handlers
    return code, capfd.readouterr().err


@pytest.mark.slow
def test_every_readme_command_runs(tmp_path, monkeypatch, capfd):
    from eval import corpus
    from stp.data.corpus import CORPUS_NAME

    commands = readme_commands()
    assert len(commands) >= 20 and "make demo" in commands
    work, home = tmp_path / "work", tmp_path / "home"
    (home / "videos").mkdir(parents=True)
    work.mkdir()
    for k in range(2):
        write_toy_video(home / "videos" / f"clip{k}.mp4", offset=5 * k)
    manifest = write_egoclip(tmp_path / "egoclip", {("v1", "narration_pass_1", 0): 12, ("v2", "narration_pass_1", 3): 12})
    torch.manual_seed(0)
    from stp.models import create_model

    torch.save({"model": create_model("mae_vit_tiny_patch16", img_size=64, depth=2).state_dict()}, work / "my_checkpoint.pth")
    cache = tmp_path / "cache"  # the default corpus, prebuilt at a tiny size (the real build is the same code)
    corpus.build_corpus(cache / "corpus" / CORPUS_NAME, tasks=["reach"], episodes=2, horizon=12, image_size=32,
                        workers=1, progress=False)
    placeholders = {"/data/egoclip.csv@/data/ego4d_frames": f"{manifest}@{tmp_path / 'egoclip' / 'frames'}"}
    env = {**os.environ, "HOME": str(home), "STP_CACHE": str(cache), "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    ran = 0
    for command in commands:
        argv = tiny(command, placeholders)
        if argv is None:
            continue
        if argv[1:3] == ["-m", "stp.cli"]:  # the stp CLI's own main, in this process: no interpreter start per command
            code, stderr = run_stp(argv[3:], work, env, monkeypatch, capfd)
        else:  # torchrun: its processes are the point
            result = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=600)
            code, stderr = result.returncode, result.stderr
        assert code == 0, f"README command failed: {command}\n{stderr[-3000:]}"
        ran += 1
    assert ran == len(commands) - len([c for c in commands if c in COVERED])
    assert (work / "runs" / "report" / "report.md").is_file() and (work / "runs" / "report" / "mine" / "report.md").is_file()
    assert (work / "demos" / "metaworld" / "assembly" / "meta" / "info.json").is_file()  # one dataset per task, one task too
    assert (work / "runs" / "post_pretrain" / "metaworld_cpu" / "checkpoints").is_dir()


def test_readme_commands_all_have_a_tiny_form():
    """Cheap: every README command is known to the runner above (a new example needs its tiny form)."""
    for command in readme_commands():
        tiny(command, {})
