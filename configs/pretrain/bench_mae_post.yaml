# Post-pre-training of the benchmark's tiny MAE on one suite's demos (Table 5), keeping the MAE objective.
_base_: bench_mae.yaml
optim:
  warmup_steps: 10
max_steps: 200
checkpoint_every: 100
preview_every: 100
run_dir: runs/benchmark_cpu/post_pretrain/mae
