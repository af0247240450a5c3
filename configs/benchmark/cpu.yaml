# `make benchmark-cpu`: the whole CPU benchmark (eval/benchmark/; docs/results-cpu.md is generated from its run).
# Random init vs tiny MAE vs tiny STP, frozen and post-pre-trained, and the MaskViT trunk, on 5 MetaWorld,
# 5 DMControl and 5 Kitchen tasks x 3 seeds, identical episode seeds for every encoder; episodes per evaluation
# sized from the random-init floor's measured variance (sizing). See `--estimate` for its cost; the reduced variant
# (one task per suite, ~4.5 h of stages on 2 cores, resumable) is configs/benchmark/cpu_reduced.yaml.
out: runs/benchmark_cpu
profile: cpu
image_size: 112
# Corpus: every episode kept; MetaWorld tasks that share no object with the evaluation tasks (eval/corpus.py's
# twelve), random motions in dm_control domains that no DMControl protocol evaluates (DMControlSuite.held_out_tasks:
# not reacher, point_mass or cartpole, the cpu protocol's, nor finger, cheetah, walker, the paper's), the kitchen's
# top burner (approaches and turns by the noisy IK expert) and random joint motions in the kitchen scene.
# Seeds 10000+ / 20000+ / 30000+: far from every evaluation seed (100-424) and the demos (5000+).
# horizon = recorded frames (40 / 25 / 12.5 frames per simulated second, eval/suites/motions.py).
corpus:
  - suite: metaworld
    tasks: ["basketball:expert", "box-close:expert", "coffee-push:expert", "dial-turn:expert", "door-open:expert",
            "faucet-open:expert", "lever-pull:expert", "pick-place:expert", "plate-slide:expert", "push:expert",
            "sweep-into:expert", "window-open:expert",
            "basketball:random", "coffee-push:random", "door-open:random", "lever-pull:random", "push:random", "window-open:random"]
    episodes: 4
    horizon: 75            # 150 control steps: noisy experts solve these tasks in ~40-140 steps
    base_seed: 10000
    action_noise: 0.3
    stop_after_success: 10
  - suite: dmcontrol
    tasks: ["pendulum-swingup:random", "acrobot-swingup:random", "hopper-stand:random", "hopper-hop:random",
            "ball_in_cup-catch:random", "fish-swim:random", "swimmer-swimmer6:random", "manipulator-bring_ball:random"]
    episodes: 4
    horizon: 100           # 4 s of simulated time
    base_seed: 20000
    action_noise: 0.3
  - suite: kitchen
    tasks: ["top-burner:expert", "top-burner:random"]
    episodes: 6
    horizon: 100           # 8 s
    base_seed: 30000
    action_noise: 0.1
images_per_step: 64        # both objectives: STP 32 pairs, MAE 64 frames per step (same images seen, same steps)
pretrain:
  mae: pretrain/bench_mae
  stp: pretrain/bench_stp
post_pretrain:
  mae: pretrain/bench_mae_post
  stp: pretrain/bench_stp_post
pretrain_overrides: []
post_pretrain_overrides: []
random_arch: vit_tiny_patch8
baseline: random-init
suites:
  - suite: metaworld
    seeds: [100, 200, 300]
    demo_base_seed: 5000
    post_pretrain_overrides: [data.frame_interval=4]   # 80 Hz demos: 50 ms
    attention_frames: [0, 60, 120, 180]
  - suite: dmcontrol
    seeds: [100, 200, 300]
    demo_base_seed: 5000
    post_pretrain_overrides: [data.frame_interval=4]
    attention_frames: [0, 100, 200, 300]
  - suite: kitchen
    seeds: [123, 223, 323]  # apart by more than the largest episode count, so no two seeds share episodes
    demo_base_seed: 5000
    post_pretrain_overrides: [data.frame_interval=2]   # 12.5 Hz demos: 160 ms
    attention_frames: [0, 40, 80, 120]
sizing:
  enabled: true
  tasks: 5
  episodes: 8
  target_half_width: 10.0
  min_episodes: 5
  max_episodes: 25
maskvit: true
maskvit_config: maskvit/cpu
maskvit_overrides: []
workers: 2
results_page: docs/results-cpu.md
command: make benchmark-cpu
