# Predictive-sampling MPC experts for DMControl (eval/suites/experts/planner.py, PlannerConfig per task).
# Starting points: the settings seen to work in shared/reference/bc-protocols.md.
# One block per task (the task name with '_'), e.g. override walker_walk.horizon=25.
# nthread: rollout threads (0 = one per CPU core, 1 = the calling thread).
nthread: 0
reacher_easy:
  num_samples: 32
  horizon: 20
  num_knots: 3
  noise_std: 0.5
  iterations: 1
  method: mppi  # exp-weighted average of the candidates: same returns, half the action jitter
  temperature: 0.05
reacher_hard:
  num_samples: 32
  horizon: 20
  num_knots: 3
  noise_std: 0.5
  iterations: 1
  method: mppi  # exp-weighted average of the candidates: same returns, half the action jitter
  temperature: 0.05
walker_stand:  # H=30 / noise 0.5 cannot get up from some starts (seeds 4, 5 lie on the floor)
  num_samples: 32
  horizon: 40
  num_knots: 5
  noise_std: 1.0
  iterations: 1
  method: mppi  # exp-weighted average of the candidates: same returns, half the action jitter
  temperature: 0.05
  timestep_scale: 2
walker_walk:
  num_samples: 32
  horizon: 20
  num_knots: 4
  noise_std: 0.5
  iterations: 1
  method: mppi  # exp-weighted average of the candidates: same returns, half the action jitter
  temperature: 0.05
  timestep_scale: 2
cheetah_run:  # K=64, H=50, 10 knots, 3 iters (the reference table's) reached 645 +- 19 here (seeds 1-5)
  num_samples: 192
  horizon: 40
  num_knots: 8
  noise_std: 1.0
  iterations: 2  # keep-the-best: mppi averaging lowered the return (0.58 vs 0.67 per step at steps 225-300)
finger_spin:
  num_samples: 64
  horizon: 25
  num_knots: 25
  noise_std: 1.5
  iterations: 2  # keep-the-best: quick flicks (averaging was worse, shared/reference)
