# MetaWorld, the STP paper's protocol (Tables 5-7) on the CortexBench `mujoco_vc` set-up:
# 25 demos per task, the top_cap2 view rendered at 256 px (every encoder resizes the whole frame to 224, antialiased bilinear, no crop),
# RGB + proprio (hand xyz + gripper), history 3, seeds 100/200/300 x 25 episodes, 500 steps,
# success at the last step. v3 dynamics differ from the reference's v2 (see docs/metaworld.md).
suite: metaworld
tasks: [assembly, bin-picking, button-press-topdown, drawer-open, hammer]
cameras: [top_cap2]
image_size: 256
encoder_image_size: 224   # every encoder of a comparison sees 224 px (14x14 tokens at patch 16)
demo_base_seed: 100000   # demo scenes far from the evaluation seeds (stp bc refuses overlapping demos)
history_window: 3
use_proprio: true
seeds: [100, 200, 300]
episodes: 25
horizon: 500
metric: success
num_demos: 25
render:
  shadows: false
  reflections: false
bc_epochs: 100
bc_batch_size: 256
bc_lr: 1.0e-3
bc_eval_every: 5
bc_policy: mlp3_relu
