# `stp demos`: expert demonstrations into LeRobot datasets (eval/demos.py DemosConfig). Unset (null or
# empty) settings come from the suite's protocol, configs/suites/{suite}/{profile}.yaml.
suite: metaworld
tasks: []                 # default: the suite's evaluation tasks
root: ""                  # default demos/{suite}; one dataset per task under it unless one_dataset
profile: cpu
episodes: null            # kept episodes per task (default: the protocol's num_demos)
base_seed: null           # first episode seed (default: the protocol's demo_base_seed, far from the evaluation seeds)
cameras: []
image_size: null
horizon: null
shadows: null             # null (both): the protocol's render settings
reflections: null
action_noise: 0.0
stop_after_success: null
keep_failed: false
video: false              # true: lossy AV1 video instead of lossless PNG frames (docs/evaluation.md)
one_dataset: false
workers: 1
overwrite: false
corpus: false             # build the default pre-training corpus instead
protocol_overrides: []  # SuiteProtocol key=value, e.g. [demo_min_fraction=0.9, "expert_returns.reacher-hard=200"]
