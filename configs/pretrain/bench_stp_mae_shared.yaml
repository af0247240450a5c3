# What the benchmark's tiny MAE and tiny STP share (bench_mae.yaml, bench_stp.yaml; configs/benchmark/cpu.yaml):
# ViT-tiny with 8 px patches at 112 px = 196 patches, so STP's 95% future mask keeps 9 visible (the paper's 9 of
# 196 at 224 px / 16 px); the same corpus, augmentation, optimiser, schedule and steps, and the same images per
# step (STP 32 pairs = 64 frames, MAE 64 frames): "same budget" = images seen (and steps). Compute differs and
# is logged (metrics.jsonl samples_per_s, the benchmark's stage log wall time).
data:
  image_size: 112
  frame_interval: 4     # recorded frames: the corpus records ~40 / 25 / 12.5 frames/s (MetaWorld / DMControl / Kitchen)
  sampling: fixed
  frames_per_sample: 4
  num_workers: 2
  augment:
    scale: [0.8, 1.0]   # the same crops for both objectives (STP's release; MAE's reference uses (0.2, 1))
optim:
  base_lr: 1.5e-3
  warmup_steps: 50
max_steps: 1200
amp: auto            # bf16 on CPUs with AMX / AVX512-BF16, fp32 elsewhere; the page's pre-training table records which
threads: 1
checkpoint_every: 200
keep_last: 2
log_every: 10
preview_every: 200
