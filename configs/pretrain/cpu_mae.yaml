# MAE with the same encoder, data and schedule as cpu_stp: single frames, 75% masking, norm-pix loss.
# Crop scale: STP's (0.8, 1), stated here, not MAE's reference (0.2, 1) (the gpu profile's): on the
# 112 px corpus renders a 20% crop keeps ~50 px of a 112 px frame, and the CPU comparison changes one
# thing between MAE and STP, the objective.
model:
  name: mae_vit_tiny_patch16
  kwargs:
    mask_ratio: 0.75
    decoder_embed_dim: 128
    decoder_depth: 2
    decoder_num_heads: 4
data:
  image_size: 112
  num_frames: 1
  frame_interval: 8   # the corpus runs at 80 steps/s of simulated control, much faster motion per frame than Ego4D at 30 fps
  sampling: fixed
  frames_per_sample: 8
  num_workers: 2
  augment:
    scale: [0.8, 1.0]   # STP's, deliberately (see above); MAE's reference is [0.2, 1.0]
optim:
  base_lr: 1.5e-3     # short runs on small batches want a larger lr than the paper's 1.5e-4
  warmup_steps: 30
batch_size: 32
max_steps: 400
amp: auto           # bf16 autocast on CPUs with AMX / AVX512-BF16 (docs/models.md), fp32 elsewhere
threads: 1          # with 2 loader workers on 2 cores, more main-process threads spin and slow everything down
checkpoint_every: 100
keep_last: 2
log_every: 10
preview_every: 100
run_dir: runs/pretrain/cpu_mae
