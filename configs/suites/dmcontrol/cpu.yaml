# DMControl on a 2-core CPU: the paper's protocol shrunk (fewer demos, one seed, 5 episodes,
# 112 px without shadows). Episodes keep their 1000 steps so the score keeps its meaning
# (return / 10, max 100); a planner demo costs 4-160 s per episode on the shared 2-core sandbox
# (docs/dmcontrol.md).
_base_: gpu.yaml
image_size: 112
encoder_image_size: 112   # every encoder (random init, checkpoints) sees 112 px: 7x7 tokens at patch 16
seeds: [100]
episodes: 5
num_demos: 10
# BC (docs/evaluation.md): the paper's 100 epochs (seconds on cached embeddings), evaluated at
# epochs 50 and 100 only: a 1000-step rollout is the cost on a CPU.
bc_epochs: 100
bc_eval_every: 50
