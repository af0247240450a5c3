# DMControl on a 2-core CPU: the paper's protocol shrunk (fewer demos, one seed, 5 episodes,
# 112 px without shadows, 250-step episodes). The score is 100 x return / the expert's return over the
# same 250 steps (score: expert; the gpu profile keeps the paper's return / 10 at 1000 steps), so it
# keeps a 0-100 meaning; demos are kept only when they reach 90% of that return. expert_returns: the
# planner expert (configs/experts/dmcontrol.yaml) over 250 steps, seeds 300000+ (4 episodes, reacher 8),
# `stp experts --suite dmcontrol --task T --episodes 4 --base-seed 300000 horizon=250`
# (docs/calibration/experts_dmcontrol_*.json; docs/evaluation.md "Calibration").
_base_: gpu.yaml
horizon: 250
score: expert
expert_returns:
  finger-spin: 210.2
  reacher-hard: 232.4
  cheetah-run: 126.9
  walker-stand: 245.0
  walker-walk: 237.7
demo_min_fraction: 0.9
demo_expert: planner
image_size: 112
encoder_image_size: 112   # every encoder (random init, checkpoints) sees 112 px: 7x7 tokens at patch 16
seeds: [100]
episodes: 5
num_demos: 10
# BC (docs/evaluation.md): the paper's 100 epochs (seconds on cached embeddings), evaluated at
# epochs 50 and 100 only: a 1000-step rollout is the cost on a CPU.
bc_epochs: 100
bc_eval_every: 50
