# Post-pre-training (STP paper Table 5) of the benchmark's tiny STP on one suite's demos: the objective of the
# checkpoint, frame interval 4 of the demos' native control steps (the runner may override it per suite).
_base_: bench_stp.yaml
data:
  frame_interval: 4
optim:
  warmup_steps: 10
max_steps: 200
checkpoint_every: 100
preview_every: 100
run_dir: runs/benchmark_cpu/post_pretrain/stp
