"""`stp sweep`: (encoder, task, seed) bc runs through submitit's local executor, resumable, then the report."""

import argparse
import json
import tomllib
from pathlib import Path

import pytest
import torch

from eval.sweep import SweepConfig, SweepEncoder, register, run_configs, slurm_parameters
from stp.config import load_config
from stp.errors import ConfigError
from stp.models import create_model
from test_features import shared_demos

PROTOCOL = ["episodes=2", "horizon=20", "bc_epochs=2", "bc_eval_every=0", "image_size=64", "num_demos=2"]


def sweep(argv):
    parser = argparse.ArgumentParser()
    register(parser)
    args = parser.parse_args(argv)
    return args.func(args)


def test_sweep_config_runs_and_slurm_parameters(tmp_path):
    config = load_config(SweepConfig, "sweep/example", ["demos=demos", f"out={tmp_path}", "tasks=[reach]", "seeds=[0, 1]", "slurm.array_parallelism=4"])
    runs = run_configs(config)
    assert len(runs) == len(config.encoders) * 2
    dinov2 = [r for r in runs if r.name == "dinov2-vitb14-reg"][1]
    assert (dinov2.tasks, dinov2.seeds, dinov2.encoder_options["pool"]) == (("reach",), (1,), "cls")
    assert dinov2.out == str(tmp_path / "runs" / "dinov2-vitb14-reg" / "reach" / "seed1")
    from submitit.slurm.slurm import _make_sbatch_string  # the sbatch script SlurmExecutor submits (no cluster here)

    script = _make_sbatch_string("python -m job", tmp_path / "%j", map_count=len(runs), **slurm_parameters(config.slurm))
    for line in ["--partition=gpu", "--time=360", "--gpus-per-node=1", "--cpus-per-task=10", "--mem=64GB", f"--array=0-{len(runs) - 1}%4"]:
        assert f"#SBATCH {line}\n" in script
    assert "source .venv/bin/activate" in script
    with pytest.raises(ConfigError, match="slurm.partition: required"):
        load_config(SweepConfig, "sweep/example", ["demos=d", "slurm.partition="])
    with pytest.raises(ConfigError, match="executor='pbs': expected local or slurm"):
        load_config(SweepConfig, "sweep/default", ["demos=d", "encoders=[{spec: random:vit_tiny_patch16}]", "executor=pbs"])
    with pytest.raises(ConfigError, match="repeat"):
        load_config(SweepConfig, "sweep/default", ["demos=d", "encoders=[{spec: a.pth}, {spec: b/a.pth}]"])


def test_sweep_is_a_registered_command():
    from stp.registry import declared_commands

    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert declared_commands()["sweep"] == "eval.sweep:register"
    assert any(dep.startswith("submitit") for dep in pyproject["project"]["dependencies"])


@pytest.mark.slow
def test_local_sweep_runs_bc_resumes_and_reports(tmp_path_factory, tmp_path, capsys):
    demos = shared_demos(tmp_path_factory)
    torch.manual_seed(1)
    torch.save({"model": create_model("mae_vit_tiny_patch16", img_size=64).state_dict()}, tmp_path / "vc1_tiny.pth")
    out, cache = tmp_path / "sweep", tmp_path / "cache"
    encoders = json.dumps([{"spec": "random:vit_tiny_patch16:64", "name": "random"},
                           {"spec": f"vc1:{tmp_path / 'vc1_tiny.pth'}", "name": "vc1", "options": {"pool": "mean"}}])
    argv = ["--demos", str(demos), "--out", str(out), "--task", "drawer-open", "--seed", "100",
            *[f"--set={o}" for o in PROTOCOL], f"encoders={encoders}", "workers=0", "local.parallel=2", "local.threads=1", "poll_s=0.5",
            f"cache_dir={cache}"]
    assert sweep(argv) == 0
    printed = capsys.readouterr().out
    assert "sweep: 2 runs, 0 already complete, 2 submitted, 0 failed, 2 complete" in printed
    records = {}
    for name in ("random", "vc1"):
        lines = (out / "runs" / name / "drawer-open" / "seed100" / "results.jsonl").read_text().splitlines()
        records[name] = [json.loads(line) for line in lines]
        assert [(r["task"], r["seed"], r["epoch"], r["final"]) for r in records[name]] == [("drawer-open", 100, 2, True)]
    assert records["vc1"][0]["encoder"]["settings"] == {"format": "vc1", "pool": "mean"}  # the pooling, with the results
    assert len(list(cache.glob("*.safetensors"))) == 2  # one shared cache: one embedding file per encoder
    assert len(list((out / "submitit").glob("**/*_result.pkl"))) == 2
    report = (out / "report" / "report.md").read_text()
    assert "| random |" in report and "| vc1 |" in report and (out / "report" / "best.png").is_file()

    # Rerun: both runs are complete, nothing is submitted, the results are untouched.
    before = {name: (out / "runs" / name / "drawer-open" / "seed100" / "results.jsonl").read_text() for name in records}
    assert sweep(argv) == 0
    assert "sweep: 2 runs, 2 already complete, 0 submitted, 0 failed, 2 complete" in capsys.readouterr().out
    assert before == {name: (out / "runs" / name / "drawer-open" / "seed100" / "results.jsonl").read_text() for name in records}
    assert len(list((out / "submitit").glob("**/*_result.pkl"))) == 2
