# MaskViT on a 2-core CPU: the paper's design at toy width. 64 px frames (corner camera) -> 16 x 16
# codes (x4 tokenizer), 6-frame clips (1 context + 5 predicted), 2 blocks of spatial (1x16x16) +
# spatiotemporal (6x4x4) window layers at 64 dim, action-conditioned, 256 random-action MetaWorld
# reach videos; on the shared 2-core AMD EPYC (fp32) videos 105 s, tokenizer 87 s, transformer 2985 s for
# 800 steps of batch 8 (docs/maskvit.md, Commands), so ~2.5 h for the profile's 2400. CEM sized down
# (docs/maskvit.md): 32 samples, horizon 5, 2 iterations, 10% elites, 3 decoding steps, 15 control
# steps of 4 physics steps (the paper's T = 15), replanning every 3.
_base_: gpu.yaml
run_dir: runs/maskvit_cpu
threads: 1
videos:
  episodes: 256
  frames: 6
  warmup_steps: 10  # clips start anywhere in the first 10 of a 15-step planning episode's control steps
  approach_fraction: 0.5  # half the videos are noisy approaches to the goal: states near it, where planning ends
  approach_noise: 0.3
held_out_episodes: 8
tokenizer:
  channels: [16, 32, 32]
  res_blocks: 1
  latent_dim: 32
  codebook_size: 256
  codebook_dim: 16
  disc_start_step: -1
tokenizer_train:
  batch_size: 16
  max_steps: 300
  amp: none  # fp32, as docs/maskvit.md measured it (amp auto is bf16 on AMX CPUs since issue 14)
  optim:
    lr: 1.0e-3
    min_lr: 1.0e-3
  checkpoint_every: 100
  log_every: 10
model:
  codebook_size: 256
  frames: 6
  embed_dim: 64
  depth: 2
  num_heads: 4
  spatiotemporal_window: [6, 4, 4]
  context_frames: 1  # one context frame + the horizon of 5
train:
  batch_size: 8
  max_steps: 2400
  amp: none  # fp32, as docs/maskvit.md measured it
  optim:
    lr: 1.0e-3
    warmup_steps: 60
  checkpoint_every: 200
  log_every: 10
decode:
  steps: 8
  schedule: cosine
  temperature: 4.5
  top_p: 1.0
plan:
  horizon: 5
  samples: 32
  iterations: 2
  elite_fraction: 0.1
  replan_every: 3
  decode_steps: 3
  episode_steps: 15
  # At 32 samples x 2 iterations the paper's rule (execute the best sample, replan from scratch) gave
  # the simulator oracle 0/5 successes, executing the elites' mean with warm starts 2/5 (docs/maskvit.md).
  execute: mean
  warm_start: true
  prediction: argmax
  episodes: 20
