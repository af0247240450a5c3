"""`stp pretrain` / `stp post-pretrain` as a submitit job: MAE's submitit_pretrain.py pattern.

    stp pretrain --config pretrain/gpu_stp --data ... launch.executor=slurm launch.nodes=4 launch.gpus_per_node=8 \
        launch.partition=gpu launch.time_min=4320

`launch.executor=slurm` submits one job of `nodes` x `gpus_per_node` tasks (sbatch through submitit; logs in
{run_dir}/submitit/) and returns; `local` runs `gpus_per_node` processes on this machine through submitit's
LocalExecutor and waits (gloo on a CPU: what the tests run). Each task takes its DDP rank, world size and
the head node's address from `submitit.JobEnvironment` and runs the one training loop (stp.train), so the
run is the same as under torchrun. At the time limit, or when SLURM preempts the job, submitit calls
`PretrainJob.checkpoint`, which requeues the job to resume from the run folder's last checkpoint: the
resumed run continues bit for bit (weights, optimiser, every rank's RNG, the data position), redoing the
steps since that checkpoint (at most `checkpoint_every`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Any

from stp.config import from_dict, to_dict
from stp.train_config import LaunchConfig, TrainConfig

log = logging.getLogger("stp.launch")


class PretrainJob:
    """The submitted callable (picklable: a config dict). submitit requeues what `checkpoint` returns."""

    def __init__(self, config: dict[str, Any], objective: str | None = None, resume: bool = False):
        self.config, self.objective, self.resume = config, objective, resume

    def __call__(self) -> str:
        import submitit

        from stp.pretraining import run_training

        env = submitit.JobEnvironment()
        job_id = "".join(c for c in str(env.job_id) if c.isdigit()) or "0"
        os.environ.update(RANK=str(env.global_rank), LOCAL_RANK=str(env.local_rank), WORLD_SIZE=str(env.num_tasks),
                          MASTER_ADDR=env.hostnames[0], MASTER_PORT=str(20000 + int(job_id) % 20000))
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        cfg = from_dict(TrainConfig, self.config, "the submitted config")
        return str(run_training(cfg, resume=self.resume, objective=self.objective))

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        """Timeout or preemption: requeue the job, resuming from the run folder's last checkpoint."""
        import submitit

        log.warning("job interrupted: requeued to resume from the last checkpoint in %s", self.config["run_dir"])
        return submitit.helpers.DelayedSubmission(PretrainJob(self.config, self.objective, resume=True))


def make_executor(launch: LaunchConfig, folder: Path) -> Any:
    """A submitit executor for `launch`: LocalExecutor (`gpus_per_node` tasks) or SlurmExecutor."""
    import submitit

    if launch.executor == "local":
        folder.mkdir(parents=True, exist_ok=True)
        executor = submitit.LocalExecutor(folder=folder)
        executor.update_parameters(tasks_per_node=launch.gpus_per_node, timeout_min=launch.time_min)
        return executor
    executor = submitit.SlurmExecutor(folder=folder / "%j", max_num_timeout=launch.max_requeues)
    executor.update_parameters(**slurm_parameters(launch))
    return executor


def slurm_parameters(launch: LaunchConfig) -> dict[str, Any]:
    """The launch config as submitit.SlurmExecutor parameters (each becomes an #SBATCH line): one task per GPU,
    USR2 two minutes before the time limit (submitit then checkpoints and requeues)."""
    optional = {key: getattr(launch, key) for key in ("account", "qos", "constraint") if getattr(launch, key)}
    return dict(
        job_name="stp-pretrain", partition=launch.partition, time=launch.time_min, nodes=launch.nodes,
        ntasks_per_node=launch.gpus_per_node, gpus_per_node=launch.gpus_per_node, cpus_per_task=launch.cpus_per_task,
        mem=f"{launch.mem_gb or 40 * launch.gpus_per_node}GB", signal_delay_s=120, setup=list(launch.setup),
        additional_parameters=dict(launch.additional_parameters), **optional,
    )


def submit(cfg: TrainConfig, resume: bool = False, objective: str | None = None) -> Any:
    """Submit the run as one job (the default corpus, when no sources are given, is resolved here, once)."""
    from stp.data.corpus import default_sources

    if not cfg.data.sources:
        cfg.data.sources = default_sources()
    config = to_dict(dataclasses.replace(cfg, launch=LaunchConfig()))  # the job itself runs in place
    executor = make_executor(cfg.launch, Path(cfg.run_dir) / "submitit")
    job = executor.submit(PretrainJob(config, objective, resume))
    log.info("submitted %s job %s: %d node(s) x %d process(es); logs in %s", cfg.launch.executor, job.job_id,
             cfg.launch.nodes, cfg.launch.gpus_per_node, job.paths.folder)
    return job
