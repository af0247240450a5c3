# The whole benchmark chain at tiny sizes (tests/test_benchmark.py): a few frames of each simulator, a few
# pre-training steps, one task per suite, 1 seed x 1 episode, short horizons. Numbers from it mean nothing.
out: runs/benchmark_smoke
profile: cpu
image_size: 32
corpus:
  - {suite: metaworld, tasks: ["push:expert", "window-open:random"], episodes: 1, horizon: 6, base_seed: 10000, action_noise: 0.3}
  - {suite: dmcontrol, tasks: ["pendulum-swingup:random", "acrobot-swingup:random"], episodes: 1, horizon: 6, base_seed: 20000, action_noise: 0.3}
  - {suite: kitchen, tasks: ["top-burner:expert"], episodes: 1, horizon: 6, base_seed: 30000, action_noise: 0.1}
images_per_step: 4
pretrain_overrides: [max_steps=2, data.num_workers=0, log_every=1, checkpoint_every=1, keep_last=2, preview_every=2, optim.warmup_steps=1, data.frame_interval=2, data.frames_per_sample=2]
post_pretrain_overrides: [max_steps=2, data.frame_interval=2, data.frames_per_sample=1]
random_arch: vit_tiny_patch8
suites:
  - {suite: metaworld, tasks: [drawer-open], seeds: [100], demo_base_seed: 5000, demo_overrides: [keep_failed=true],
     protocol_overrides: [num_demos=1, horizon=6, episodes=1, bc_epochs=2, bc_eval_every=1], attention_frames: [0, 3]}
  - {suite: dmcontrol, tasks: [reacher-hard], seeds: [100], demo_base_seed: 5000, demo_overrides: [keep_failed=true],
     protocol_overrides: [num_demos=1, horizon=6, episodes=1, bc_epochs=2, bc_eval_every=1], attention_frames: [0, 3]}
  - {suite: kitchen, tasks: [microwave], seeds: [123], demo_base_seed: 5000, demo_overrides: [keep_failed=true],
     protocol_overrides: [num_demos=1, horizon=6, episodes=1, bc_epochs=2, bc_eval_every=1], attention_frames: [0, 3]}
sizing: {enabled: true, tasks: 1, episodes: 2, target_half_width: 50.0, min_episodes: 1, max_episodes: 2}
controls: {positive_overrides: [max_steps=2, batch_size=2, data.num_workers=0, data.frames_per_sample=2, checkpoint_every=2, preview_every=2, optim.warmup_steps=1]}
proxies: {tasks: 1, episodes: 2}
maskvit: true
maskvit_overrides: [videos.episodes=2, held_out_episodes=1, tokenizer_train.max_steps=2, tokenizer_train.batch_size=2,
                    tokenizer_train.checkpoint_every=2, train.max_steps=2, train.batch_size=2, train.checkpoint_every=2]
bootstrap_reps: 200          # intervals from 200 resamples: the chain is tested, not the numbers
workers: 1
bc_workers: 0                # BC envs in the BC process: no worker process to start per `stp bc` (the test's time)
results_page: ""            # {out}/results.md
command: stp benchmark --config benchmark/smoke
