# DMControl on a 2-core CPU, calibrated (docs/evaluation.md "Calibration measured"): the three tasks whose state
# policy passes the gate (state >= 60% of the expert and >= 30 points above blind, at the lower ends of 95% intervals)
# with demos from deterministic scripted experts (eval/suites/experts/dmcontrol_scripted.py): reacher-easy,
# point_mass-easy and cartpole-balance_sparse. The paper's five stay in gpu.yaml; the planner's demos (noisy labels)
# and reacher-hard (state-BC 52% of the expert at 100 demos) did not pass. 100 demos (reacher-easy's state policy
# reaches 30% of the expert with 25, 98% with 100), 112 px without shadows, 3 seeds x 10 episodes of 250 steps.
# The score is 100 x return / the expert's return over the same 250 steps (score: expert; the gpu profile keeps the
# paper's return / 10 at 1000 steps), so it keeps a 0-100 meaning; demos are kept when they reach 70% of that
# return (a scripted expert never fails, but its return depends on the start: 90% keeps only near starts).
# expert_returns: 250-step returns on seeds 300000+ (8 episodes; docs/calibration/experts_dmcontrol_*.json):
# the scripted experts for the three tasks, `stp experts --suite dmcontrol --task T --episodes 8 --base-seed 300000
# --profile gpu horizon=250 expert=scripted`; the planner for the other tasks (--set demo_expert=planner).
_base_: gpu.yaml
tasks: [reacher-easy, point_mass-easy, cartpole-balance_sparse]
horizon: 250
score: expert
expert_returns:
  reacher-easy: 228.9
  point_mass-easy: 174.2
  cartpole-balance_sparse: 250.0
  finger-spin: 210.2
  reacher-hard: 232.4
  cheetah-run: 126.9
  walker-stand: 245.0
  walker-walk: 237.7
demo_min_fraction: 0.7
demo_expert: scripted
image_size: 112
encoder_image_size: 112   # every encoder (random init, checkpoints) sees 112 px: 7x7 tokens at patch 16
seeds: [100, 200, 300]
episodes: 10
num_demos: 100
# BC (docs/evaluation.md): the paper's 100 epochs (seconds on cached embeddings), evaluated at the last epoch only:
# a rollout is the cost on a CPU.
bc_epochs: 100
bc_eval_every: 100
