# MetaWorld on a 2-core CPU: the paper's protocol shrunk so one task x seed runs in minutes.
# The scripted experts first succeed at step 60-155 on the five tasks (docs/metaworld.md), so a
# 200-step horizon leaves every expert >= 45 steps of holding the success state, which the
# reference's last-step success metric needs. 112 px renders without shadows (~4x faster).
_base_: gpu.yaml
image_size: 112
encoder_image_size: 112   # every encoder (random init, checkpoints) sees 112 px: 7x7 tokens at patch 16
# BC (eval/bc.py, docs/evaluation.md): the paper's 3 base seeds and 100 epochs (training is
# seconds on cached embeddings); 5 episodes per evaluation and 2 evaluation points (epochs 50
# and 100) instead of 25 episodes x 20 points: rollouts are the cost on a CPU.
seeds: [100, 200, 300]
episodes: 5
horizon: 200
num_demos: 10
bc_epochs: 100
bc_eval_every: 50
