"""`stp pretrain launch.executor=...`: the run as a submitit job (MAE's submitit_pretrain.py pattern). Two gloo
processes under the local executor train like torchrun's, and a job preempted mid-run is requeued and
resumes from its last checkpoint to the same final weights; the SLURM job's sbatch file carries the
nodes, GPUs, partition and time of the config."""

import os
import signal
import time
from pathlib import Path

import pytest
import torch

from stp.config import from_dict, to_dict
from stp.launch import PretrainJob, slurm_parameters, submit
from stp.train_config import LaunchConfig, TrainConfig
from test_train import make_config, read_metrics, weights


def two_process_config(video_folder, run_dir: Path, **top) -> TrainConfig:
    cfg = make_config(video_folder, run_dir, "stp", batch_size=4, **top)
    cfg.launch = LaunchConfig(executor="local", gpus_per_node=2, time_min=20)
    return cfg


def task_pid(job_id: str, rank: int) -> int | None:
    """The pid of a local submitit job's task `rank` (its environment names the job and the rank)."""
    for proc in Path("/proc").iterdir():
        try:
            environ = (proc / "environ").read_bytes().split(b"\0")
        except (OSError, PermissionError):
            continue
        if f"SUBMITIT_LOCAL_JOB_ID={job_id}".encode() in environ and f"SUBMITIT_LOCAL_GLOBALID={rank}".encode() in environ:
            return int(proc.name)
    return None


@pytest.mark.slow
def test_two_local_processes_and_a_preempted_job_resumes_bit_exact(video_folder, tmp_path, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # the job's processes inherit it
    steps = dict(max_steps=24, checkpoint_every=4, keep_last=10, log_every=1)
    reference = submit(two_process_config(video_folder, tmp_path / "reference", **steps))
    final = Path(reference.results()[0])
    assert final.name == "step_00000024"
    log = (tmp_path / "reference" / "train.log").read_text()
    assert "effective batch 8 (4 x 2 processes" in log  # two DDP ranks from submitit's job environment

    job = submit(two_process_config(video_folder, tmp_path / "preempted", **steps))
    checkpoints = tmp_path / "preempted" / "checkpoints"
    deadline = time.monotonic() + 300
    while not (checkpoints / "step_00000008" / "model.safetensors").is_file() and time.monotonic() < deadline:
        time.sleep(0.05)
    pid = task_pid(job.job_id, 0)
    assert pid is not None and not (checkpoints / "step_00000024").exists(), "the run ended before it could be preempted"
    os.kill(pid, signal.SIGUSR2)  # what SLURM sends on preemption: rank 0 checkpoints (requeues) and exits
    resumed = Path(job.results()[0])
    assert "resumed from" in (tmp_path / "preempted" / "train.log").read_text()
    a, b = weights(final), weights(resumed)
    assert a.keys() == b.keys() and all(torch.equal(a[name], b[name]) for name in a)
    loss = {r["step"]: r["loss"] for r in read_metrics(tmp_path / "reference")}
    assert all(loss[r["step"]] == r["loss"] for r in read_metrics(tmp_path / "preempted"))  # redone steps agree too


def test_the_slurm_job_is_one_sbatch_of_nodes_x_gpus_with_requeue(tmp_path):
    launch = LaunchConfig(executor="slurm", nodes=4, gpus_per_node=8, partition="learnfair", time_min=4320,
                          constraint="volta32gb", setup=("source /opt/venv/bin/activate",))
    from submitit.slurm.slurm import _make_sbatch_string  # the sbatch script SlurmExecutor submits (no cluster here)

    sbatch = _make_sbatch_string("python -m submitit.core._submit", tmp_path / "%j", **slurm_parameters(launch))
    lines = set(sbatch.splitlines())
    for line in ("#SBATCH --nodes=4", "#SBATCH --ntasks-per-node=8", "#SBATCH --gpus-per-node=8", "#SBATCH --partition=learnfair",
                 "#SBATCH --time=4320", "#SBATCH --mem=320GB", "#SBATCH --constraint=volta32gb", "#SBATCH --signal=USR2@120",
                 "#SBATCH --job-name=stp-pretrain", "source /opt/venv/bin/activate"):
        assert line in lines, (line, sbatch)


def test_the_job_takes_its_rank_and_world_from_submitit_and_checkpoint_requeues_a_resume(video_folder, tmp_path):
    cfg = make_config(video_folder, tmp_path / "run", "mae", max_steps=1)
    job = PretrainJob(to_dict(cfg))
    again = job.checkpoint()
    assert again.function.resume and again.function.config == job.config
    assert from_dict(TrainConfig, again.function.config) == cfg
    with pytest.raises(ValueError, match="launch.partition is required"):
        from_dict(TrainConfig, {"launch": {"executor": "slurm"}}).validate()
