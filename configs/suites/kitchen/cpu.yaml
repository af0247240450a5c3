# Franka Kitchen on a 2-core CPU: the paper's protocol shrunk so one task x seed runs in minutes.
# Two 112 px views without shadows (shadows cost ~8x per frame on Mesa llvmpipe); 10 demos,
# 5 episodes per evaluation and 2 evaluation points. The two views' features are concatenated into
# one policy (views: concat), not R3M's one policy per view (the gpu profile): one set of rollouts
# per evaluation instead of two, half the rollout cost. The experts finish within 130 steps
# (docs/kitchen.md), so the 150-step horizon is kept.
_base_: gpu.yaml
image_size: 112
encoder_image_size: 112   # every encoder (random init, checkpoints) sees 112 px: 7x7 tokens at patch 16
episodes: 5
num_demos: 10
views: concat
bc_epochs: 100
bc_eval_every: 50
