# `stp sweep` (eval/sweep.py SweepConfig): every (encoder, task, seed) `stp bc` run as a submitit job,
# then `stp report` over them. `encoders` and `demos` have no default: write a sweep YAML that starts with
# `_base_: default.yaml` (configs/sweep/example.yaml) or give them as overrides.
out: runs/sweep
suite: metaworld
profile: cpu
protocol_overrides: []       # SuiteProtocol key=value for every run, e.g. [episodes=10]
tasks: []                    # default: the protocol's
seeds: []                    # default: the protocol's
videos: 0                    # stp bc videos: k (MP4s + a PNG grid per (encoder, task) of the first seed)
workers: 2                   # env worker processes per run
device: auto
cache_dir: ""                # shared embedding cache (default $STP_CACHE/embeddings)
executor: local              # local (submitit LocalExecutor) | slurm
local:
  parallel: 1                # runs at once on this machine
  threads: 0                 # torch threads per run (0: torch's default; cores / parallel avoids oversubscription)
  timeout_min: 600
slurm:
  partition: ""              # required with executor: slurm
  time_min: 240
  gpus_per_node: 1
  cpus_per_task: 10
  mem_gb: 64
  account: ""
  qos: ""
  constraint: ""
  array_parallelism: 64      # runs of the array at once
  setup: []                  # shell lines before each job, e.g. ["source /path/to/.venv/bin/activate"]
  additional_parameters: {}  # other sbatch options, e.g. {exclude: "node[01-02]"}
poll_s: 5.0
