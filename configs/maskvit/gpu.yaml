# MaskViT at the paper's scale, Table 5's BAIR column (64 px, 1 context frame, 16 frames, action-
# conditioned, as these random-action MetaWorld videos): VQ-GAN base width 160, K = 1024, n_z 256,
# batch 320, lr 1e-4, 3e5 steps, no discriminator; transformer 6 blocks (spatial 1x16x16 +
# spatiotemporal 16x8x8), 768 dim, FFN 3072, 4 heads, batch 64, lr 3e-4, 1e5 steps; decoding square,
# 18 iterations, temperature 4.5, top-p 0.95; visual MPC of Table 6. Codes are 32-dim cosine codes of
# vector-quantize-pytorch (the issue's low-dimensional codes), not taming's 256-dim ones. Not run on a
# GPU yet (none was lent); tests/test_maskvit.py builds it and runs one training step on the CPU.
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
  # moves AWAY from the goal (Spearman mean -0.58 over 4 seeds; corner +0.77), so no planner can
  # follow it (benchmarks/planning_cost.py; docs/maskvit.md, Planning).
  camera: corner
held_out_episodes: 256
tokenizer:
  image_size: 64
  channels: [160, 320, 320]
  res_blocks: 2
  latent_dim: 256
  codebook_size: 1024
  codebook_dim: 32
  disc_start_step: -1  # BAIR: none (KITTI starts it at 2e4)
# The tokenizer's stp.train loop (a TrainConfig; run folder run_dir/tokenizer/): Adam betas (0.5, 0.9),
# constant lr (min_lr = lr, no warm-up), no weight decay, fp32; discriminator in the same optimizer.
tokenizer_train:
  batch_size: 320
  max_steps: 300000
  amp: none
  optim:
    lr: 1.0e-4
    min_lr: 1.0e-4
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
  spatiotemporal_window: [16, 8, 8]
  context_frames: 1
  action_dim: 4
train:
  batch_size: 64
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
