# `stp experts`: success / return and seconds per episode of a suite's experts (eval/experts/evaluate.py).
suite: metaworld
tasks: []              # default: the suite's evaluation tasks
episodes: 50           # seeds base_seed .. base_seed + episodes - 1 per task
base_seed: 0
profile: cpu           # the protocol giving the horizon and the metric
horizon: null
cameras: []            # none: no renderer, the experts' own cost
image_size: 112
shadows: false
action_noise: 0.0
expert: ""            # the suite's expert option (DMControl: planner | mlp | scripted); "": the protocol's demo_expert
workers: 1
json: ""
