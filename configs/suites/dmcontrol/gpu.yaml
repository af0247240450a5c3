# DMControl, the STP paper's protocol (Tables 5-7) on the CortexBench `mujoco_vc` set-up:
# 100 expert demos per task (here from the planning experts of eval/suites/experts/planner.py), camera 0
# rendered at 256 px (every encoder resizes the whole frame to 224, antialiased bilinear, no crop), RGB only (no proprio),
# history 3, seeds 100/200/300 x 25 episodes, 1000 steps (no action repeat: one step = one
# dm_control control step), metric = episode return / 10 (max 100).
suite: dmcontrol
tasks: [finger-spin, reacher-hard, cheetah-run, walker-stand, walker-walk]
cameras: ["0"]
image_size: 256
encoder_image_size: 224   # every encoder of a comparison sees 224 px (14x14 tokens at patch 16)
demo_base_seed: 100000   # demo scenes far from the evaluation seeds (stp bc refuses overlapping demos)
history_window: 3
use_proprio: false
seeds: [100, 200, 300]
episodes: 25
horizon: 1000
metric: score
num_demos: 100
render:
  shadows: false
  reflections: false
bc_epochs: 100
bc_batch_size: 256
bc_lr: 1.0e-3
bc_eval_every: 5
bc_policy: mlp3_relu
