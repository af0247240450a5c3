# The benchmark reduced to one task per suite, resumable over sessions (`make benchmark-cpu BENCHMARK=benchmark/cpu_reduced`; the
# per-stage estimate: `python -m eval.benchmark --config benchmark/cpu_reduced --estimate`: 131.5 min on the Xeon unit
# costs, about 1.4x that on an AMD EPYC without bf16, where pre-training runs in fp32; without the kitchen suite it
# measured 132.5 min against an estimate of 76.8 on an AMD EPYC with avx512_bf16 on 2026-12-25, docs/results-cpu.md:
# the estimate leaves out the probes' BC training, most of the 39.6 min its proxy-curves and proxies stages took).
# On 2026-12-25 the kitchen's stages were added to that run folder (a rerun runs only the stages it lacks): 140.2 min
# of stages, partly sharing the cores with other jobs; ~4.5 h of stages in all, so the run is split over sessions.
# On the calibrated CPU protocols (docs/calibration/gate.md): per suite only tasks that pass the gate at the demo
# count used here, so a null result has its controls beside it. What it gives up against cpu.yaml:
# - tasks: MetaWorld button-press-topdown at 25 demos (admitted at 112 px, metaworld-112), DMControl point_mass-easy
#   at 25 scripted demos (admitted, dmcontrol-112), the kitchen's hinge-cabinet at 50 DART demos (admitted,
#   kitchen-sites-50-dart); 10 episodes x 3 seeds each, the last epoch evaluated only;
# - a smaller corpus and 600 pre-training steps (38,400 images seen per encoder), 60 post-pre-training steps,
#   the positive control's 300 steps (configs/pretrain/cpu_state);
# - no MaskViT trunk: its CPU stages alone take ~2.5 h (docs/maskvit.md).
# Pre-training checkpoints every 150 steps are all kept: the proxy curves (stp probe on 10 proxy demos per task)
# show where MAE and STP leave random init before any rollout.
_base_: cpu.yaml
out: runs/benchmark_cpu_reduced
corpus:
  - suite: metaworld
    tasks: ["basketball:expert", "box-close:expert", "coffee-push:expert", "dial-turn:expert", "door-open:expert",
            "faucet-open:expert", "lever-pull:expert", "pick-place:expert", "plate-slide:expert", "push:expert",
            "sweep-into:expert", "window-open:expert", "coffee-push:random", "lever-pull:random", "push:random"]
    episodes: 4
    horizon: 75
    base_seed: 10000
    action_noise: 0.3
    stop_after_success: 10
  - suite: dmcontrol
    tasks: ["pendulum-swingup:random", "acrobot-swingup:random", "hopper-stand:random", "hopper-hop:random",
            "ball_in_cup-catch:random", "fish-swim:random", "swimmer-swimmer6:random", "manipulator-bring_ball:random"]
    episodes: 4
    horizon: 100
    base_seed: 20000
    action_noise: 0.3
  - suite: kitchen
    tasks: ["top-burner:expert", "top-burner:random"]
    episodes: 6
    horizon: 100
    base_seed: 30000
    action_noise: 0.1
pretrain_overrides: [max_steps=600, checkpoint_every=150, keep_last=4, preview_every=150, optim.warmup_steps=60]
post_pretrain_overrides: [max_steps=60, checkpoint_every=60, keep_last=1, preview_every=60, optim.warmup_steps=6]
controls:
  positive_overrides: [data.num_workers=1, max_steps=300]
suites:
  - suite: metaworld
    tasks: [button-press-topdown]
    seeds: [100, 200, 300]
    demo_base_seed: 5000
    protocol_overrides: [num_demos=25, episodes=10, bc_eval_every=100]
    post_pretrain_overrides: [data.frame_interval=4]
    attention_frames: [0, 60, 120, 180]
  - suite: dmcontrol
    tasks: [point_mass-easy]
    seeds: [100, 200, 300]
    demo_base_seed: 5000
    protocol_overrides: [num_demos=25, episodes=10, bc_eval_every=100]
    post_pretrain_overrides: [data.frame_interval=4]
    attention_frames: [0, 60, 120, 180]
  - suite: kitchen
    tasks: [hinge-cabinet]
    seeds: [123, 223, 323]
    demo_base_seed: 100000
    protocol_overrides: [num_demos=50, episodes=10]
    post_pretrain_overrides: [data.frame_interval=2]
    attention_frames: [0, 40, 80, 120]
sizing:            # the pilot measures the floor's and the state row's variance (the scale section); episodes stay 10,
  enabled: true    # the calibration's (the gate measured the state row there)
  tasks: 2
  episodes: 4
  min_episodes: 10
  max_episodes: 10
proxies:
  tasks: 2
  episodes: 10
maskvit: false
results_page: docs/results-cpu.md
command: make benchmark-cpu BENCHMARK=benchmark/cpu_reduced
