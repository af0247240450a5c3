# CPU profile: a tiny STP encoder at 112 px that trains in minutes on 2 cores.
# With no data sources it trains on the embedded default corpus (MetaWorld videos of tasks other than
# the five evaluation tasks; built on first use by `stp demos --corpus`).
model:
  name: stp_vit_tiny_patch16
  kwargs:
    current_mask_ratio: 0.75
    future_mask_ratio: 0.95
    decoder_embed_dim: 128
    decoder_depth: 2
    decoder_num_heads: 4
data:
  image_size: 112
  num_frames: 2
  frame_interval: 8   # the corpus runs at 80 steps/s of simulated control, much faster motion per frame than Ego4D at 30 fps
  sampling: fixed
  frames_per_sample: 8
  num_workers: 2
optim:
  base_lr: 1.5e-3     # short runs on small batches want a larger lr than the paper's 1.5e-4
  warmup_steps: 30
batch_size: 32
max_steps: 400
amp: auto           # bf16 autocast on CPUs with AMX / AVX512-BF16 (2.0x the tiny step there, docs/models.md), fp32 elsewhere
threads: 1          # with 2 loader workers on 2 cores, more main-process threads spin and slow everything down
checkpoint_every: 100
keep_last: 2
log_every: 10
preview_every: 100
run_dir: runs/pretrain/cpu_stp
