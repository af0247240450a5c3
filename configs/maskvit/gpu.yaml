# MaskViT at the paper's scale (ICLR 2023, Table 5, BAIR-like): 64 px frames -> 16 x 16 codes (x4),
# K = 1024, 6 blocks (spatial 1x16x16 + spatiotemporal 16x4x4), 768 dim, FFN 3072, 4 heads, 16 frames,
# Adam-style lr 3e-4 with warm-up + cosine; visual MPC of Table 6. Untested here (no GPU in this sandbox).
run_dir: runs/maskvit_gpu
threads: 8
videos:
  suite: metaworld
  task: reach
  episodes: 2000
  frames: 16
  action_repeat: 4
  hold: 2
  image_size: 64
  # corner, not the BC suite's top_cap2: in top_cap2 the pixel L2 to the goal image falls as the hand
  # moves AWAY from the goal (Spearman mean -0.55 over 4 seeds; corner +0.75), so no planner can
  # follow it (benchmarks/planning_cost.py; docs/maskvit.md, Planning).
  camera: corner
held_out_episodes: 256
tokenizer:
  image_size: 64
  channels: [128, 256, 256]
  res_blocks: 2
  latent_dim: 256
  codebook_size: 1024
  codebook_dim: 32
  disc_start_step: 20000
# The tokenizer's stp.train loop (a TrainConfig; run folder run_dir/tokenizer/): Adam betas (0.5, 0.9),
# constant lr (min_lr = lr, no warm-up), no weight decay, fp32; discriminator in the same optimizer.
tokenizer_train:
  batch_size: 64
  max_steps: 40000
  amp: none
  optim:
    lr: 3.0e-4
    min_lr: 3.0e-4
    weight_decay: 0.0
    betas: [0.5, 0.9]
    warmup_steps: 0
  data:
    sources: []
    num_workers: 0
  checkpoint_every: 2000
  log_every: 100
model:
  codebook_size: 1024
  frames: 16
  grid: 16
  embed_dim: 768
  depth: 6
  num_heads: 4
  mlp_ratio: 4.0
  spatial_window: [1, 16, 16]
  spatiotemporal_window: [16, 4, 4]
  context_frames: 1
  action_dim: 4
train:
  batch_size: 32
  max_steps: 100000
  optim:
    lr: 3.0e-4
    weight_decay: 0.0
    betas: [0.9, 0.999]
    warmup_steps: 5000
  data:
    sources: []
    num_workers: 0
  checkpoint_every: 2000
  log_every: 50
  preview_every: 1000000000
decode:
  steps: 18
  schedule: square
  temperature: 4.5
  top_p: 0.95
plan:
  horizon: 10
  samples: 256
  iterations: 3
  elite_fraction: 0.05
  beta: 0.3
  last_step_weight: 10.0
  replan_every: 3
  decode_steps: 5
  episode_steps: 15
  episodes: 50
