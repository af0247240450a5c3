# The benchmark reduced to fit 3 hours on 2 cores (`make benchmark-cpu BENCHMARK=benchmark/cpu_reduced`; the
# per-stage estimate: `python -m eval.benchmark --config benchmark/cpu_reduced --estimate`). What it gives up
# against cpu.yaml: a smaller corpus, 300 pre-training steps (19,200 images seen per encoder) and 60 post-pre-training
# steps, 10 demos per MetaWorld task and 5 elsewhere, one evaluation point (the last epoch, so "best" = "last"), at
# most 6 episodes per evaluation on MetaWorld and DMControl and 2 on the kitchen (whose steps cost 4x; sizing still
# measures the floor and reports the half-width those episodes reach), DMControl's 250-step cpu episodes
# (score = % of the expert's return over 250 steps), and no MaskViT trunk (its CPU stages take ~2.5 h: docs/maskvit.md).
_base_: cpu.yaml
out: runs/benchmark_cpu_reduced
corpus:
  - suite: metaworld
    tasks: ["basketball:expert", "box-close:expert", "coffee-push:expert", "dial-turn:expert", "door-open:expert",
            "faucet-open:expert", "lever-pull:expert", "pick-place:expert", "plate-slide:expert", "push:expert",
            "sweep-into:expert", "window-open:expert", "coffee-push:random", "lever-pull:random", "push:random"]
    episodes: 2
    horizon: 75
    base_seed: 10000
    action_noise: 0.3
    stop_after_success: 10
  - suite: dmcontrol
    tasks: ["pendulum-swingup:random", "acrobot-swingup:random", "hopper-stand:random", "hopper-hop:random",
            "ball_in_cup-catch:random", "fish-swim:random", "swimmer-swimmer6:random", "manipulator-bring_ball:random"]
    episodes: 2
    horizon: 100
    base_seed: 20000
    action_noise: 0.3
  - suite: kitchen
    tasks: ["top-burner:expert", "top-burner:random"]
    episodes: 3
    horizon: 100
    base_seed: 30000
    action_noise: 0.1
pretrain_overrides: [max_steps=300, checkpoint_every=100, preview_every=100, optim.warmup_steps=30]
post_pretrain_overrides: [max_steps=60, checkpoint_every=60, preview_every=60, optim.warmup_steps=6]
suites:
  - suite: metaworld
    seeds: [100, 200, 300]
    demo_base_seed: 5000
    protocol_overrides: [num_demos=10, bc_eval_every=100]
    post_pretrain_overrides: [data.frame_interval=4]
    attention_frames: [0, 60, 120, 180]
    max_episodes: 6
  - suite: dmcontrol
    seeds: [100, 200, 300]
    demo_base_seed: 5000
    protocol_overrides: [num_demos=5, bc_eval_every=100]   # 250-step episodes, demos >= 70% of the expert (cpu.yaml)
    post_pretrain_overrides: [data.frame_interval=4]
    attention_frames: [0, 60, 120, 180]
    max_episodes: 6
  - suite: kitchen
    seeds: [123, 223, 323]
    demo_base_seed: 5000
    protocol_overrides: [num_demos=5, bc_eval_every=100]
    post_pretrain_overrides: [data.frame_interval=2]
    attention_frames: [0, 40, 80, 120]
sizing:
  enabled: true
  tasks: 5
  episodes: 4
  target_half_width: 10.0
  min_episodes: 2
  max_episodes: 2   # the kitchen's cap (its eval steps cost 4x MetaWorld's); MetaWorld and DMControl cap at 6
maskvit: false
results_page: docs/results-cpu.md
command: make benchmark-cpu BENCHMARK=benchmark/cpu_reduced
