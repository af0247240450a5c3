# Franka Kitchen on a 2-core CPU, calibrated (docs/evaluation.md "Calibration measured", docs/calibration/gate.md):
# the three tasks whose state policy passes the gate (state >= 60% of the expert and >= 30 points above blind, at
# the lower ends of 95% intervals) with 200 demos recorded under arm-action noise 0.1 with DART labels (the noisy
# action runs, the label is the expert's action before the noise: `noise_free_labels`); the paper's 480 BC epochs
# at batch 32, evaluated at the last; 20 episodes x the paper's 3 seeds. Two 112 px views without shadows
# (shadows cost ~8x per frame on Mesa llvmpipe), their features concatenated into one policy (views: concat), not
# R3M's one policy per view (the gpu profile): half the rollout cost. The experts finish within 130 steps
# (docs/kitchen.md), so the 150-step horizon is kept. slide-cabinet is solved blind as often as with the state, and
# bottom-burner's state row stays 2 points under its bar at 100 demos: they stay in gpu.yaml.
_base_: gpu.yaml
tasks: [microwave, hinge-cabinet, light-switch]
image_size: 112
encoder_image_size: 112   # every encoder (random init, checkpoints) sees 112 px: 7x7 tokens at patch 16
episodes: 20
num_demos: 200
demo_action_noise: 0.1
demo_noise_free_labels: true
views: concat
bc_epochs: 480
bc_eval_every: 480
