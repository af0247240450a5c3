# MaskViT at the paper's scale for visual MPC: Table 5's RoboNet 64 px column, the model the paper
# plans with (A.2, Table 6), on action-conditioned MetaWorld videos: 2 context frames + the planning
# horizon of 10 = 12-frame clips; VQ-GAN base width 192, K = 1024, n_z 256, batch 720, lr 5e-4, 3e5
# steps, no discriminator; transformer 8 blocks (spatial 1x16x16 + spatiotemporal T x 4 x 4 = 12x4x4),
# 768 dim, FFN 3072, 4 heads, batch 224, lr 3e-4, 3e5 steps; decoding cosine, 7 iterations (Table 5
# gives RoboNet no temperature; 4.5, the paper's value "across datasets", for predict); visual MPC of
# Table 6 (horizon 10, 256 samples, 3 iterations, 5 decoding iterations). Codes are 32-dim cosine
# codes of vector-quantize-pytorch, not taming's 256-dim ones. Validated at load for every stage;
# not run on a GPU yet (none was lent): tests/test_maskvit.py::test_gpu_profile_runs_every_stage runs
# one step of each stage at the profile's widths, clip length and horizon (one block, tiny counts).
# (The BAIR column, for prediction only: 16 frames, 1 context frame, 6 blocks, 16x8x8 windows, width
# 160, batch 320 / 64, lr 1e-4, 1e5 transformer steps, square schedule, 18 iterations, top-p 0.95.)
run_dir: runs/maskvit_gpu
threads: 8
videos:
  suite: metaworld
  task: reach
  episodes: 2000
  frames: 12  # 2 context frames + the planning horizon
  action_repeat: 4
  hold: 2
  image_size: 64
  # corner, not the BC suite's top_cap2: in top_cap2 the pixel L2 to the goal image falls as the hand
  # moves AWAY from the goal (Spearman mean -0.58 over 4 seeds; corner +0.77), so no planner can
  # follow it (benchmarks/planning_cost.py; docs/maskvit.md, Planning).
  camera: corner
  warmup_steps: 10  # clips start anywhere in the first 10 control steps of a planning episode
  approach_fraction: 0.5  # half the videos are noisy approaches to the goal (docs/maskvit.md)
  approach_noise: 0.3
held_out_episodes: 256
tokenizer:
  image_size: 64
  channels: [192, 384, 384]
  res_blocks: 2
  latent_dim: 256
  codebook_size: 1024
  codebook_dim: 32
  disc_start_step: -1  # RoboNet 64 px: none
# The tokenizer's stp.train loop (a TrainConfig; run folder run_dir/tokenizer/): Adam betas (0.5, 0.9),
# constant lr (min_lr = lr, no warm-up), no weight decay, fp32; discriminator in the same optimizer.
tokenizer_train:
  batch_size: 720
  max_steps: 300000
  amp: none
  optim:
    lr: 5.0e-4
    min_lr: 5.0e-4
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
  frames: 12
  grid: 16
  embed_dim: 768
  depth: 8
  num_heads: 4
  mlp_ratio: 4.0
  spatial_window: [1, 16, 16]
  spatiotemporal_window: [12, 4, 4]
  context_frames: 2
  action_dim: 4
train:
  batch_size: 224
  max_steps: 300000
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
  steps: 7
  schedule: cosine
  temperature: 4.5
  top_p: 1.0
plan:
  horizon: 10
  samples: 256
  iterations: 3
  elite_fraction: 0.05
  beta: 0.3
  last_step_weight: 10.0
  replan_every: 3
  decode_steps: 5
  schedule: cosine
  prediction: argmax
  episode_steps: 15
  episodes: 50
