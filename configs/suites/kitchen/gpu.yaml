# Franka Kitchen, the STP paper's protocol (Tables 5-7) after R3M's kitchen set-up, on
# gymnasium-robotics FrankaKitchen-v1 with this suite's seeded scene randomisation
# (eval/suites/kitchen.py, docs/kitchen.md): 25 demos per task, views left_cap and right_cap
# (one policy per view, the result the mean over the two views, as in R3M), RGB + proprio
# (9 robot joints), history 1, seeds 123/124/125 x 50 episodes, success at the last step (an
# episode ends once the goal has held for 6 steps, R3M's "more than 5 steps"). 150-step horizon (12.5 Hz): see docs/kitchen.md for why not R3M's 50.
# Frames rendered at 256 px (every encoder resizes the whole frame to 224, antialiased bilinear, no
# crop, as for MetaWorld).
suite: kitchen
tasks: [slide-cabinet, light-switch, hinge-cabinet, bottom-burner, microwave]
cameras: [left_cap, right_cap]
image_size: 256
encoder_image_size: 224   # every encoder of a comparison sees 224 px (14x14 tokens at patch 16)
demo_base_seed: 100000   # demo scenes far from the evaluation seeds (stp bc refuses overlapping demos)
views: per_view           # R3M: one policy per camera, the views' mean reported; `concat`: one policy on both
history_window: 1
use_proprio: true
seeds: [123, 124, 125]
episodes: 50
horizon: 150
metric: success
num_demos: 25
render:
  shadows: false
  reflections: false
# BC: 480 epochs, batch 32, lr 1e-3 (STP Table 6) with R3M's kitchen policy
# (BatchNorm, MLP 256-256, tanh); evaluated every 48 epochs (10 evaluations, R3M: 20).
bc_epochs: 480
bc_batch_size: 32
bc_lr: 1.0e-3
bc_eval_every: 48
bc_policy: mlp2_tanh
