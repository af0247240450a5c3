# MetaWorld on a 2-core CPU, calibrated (docs/evaluation.md "Calibration measured", docs/calibration/gate.md):
# the four tasks whose state policy passes the gate with 50 demos (state >= 60% of the expert and >= 30 points
# above blind, at the lower ends of 95% intervals; bin-picking's state row reaches 63.3 [46.7, 80.0], short of its
# bar). 10 episodes x 3 seeds of 200 steps: the scripted experts first succeed at step 60-155 (docs/metaworld.md),
# so every expert holds the success state >= 45 steps, which the reference's last-step success metric needs.
# 112 px renders without shadows (~4x faster). BC: the paper's 100 epochs (seconds on cached embeddings),
# evaluated at the last epoch only, as calibrated: rollouts are the cost on a CPU.
# `make demo` and `make results-cpu` keep the earlier 10-demo, 5-episode protocol of their documented tables
# (configs/pipeline/demo.yaml, the Makefile).
_base_: gpu.yaml
tasks: [assembly, button-press-topdown, drawer-open, hammer]
image_size: 112
encoder_image_size: 112   # every encoder (random init, checkpoints) sees 112 px: 7x7 tokens at patch 16
seeds: [100, 200, 300]
episodes: 10
horizon: 200
num_demos: 50
bc_epochs: 100
bc_eval_every: 100
