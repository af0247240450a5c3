# `make demo`: the default pipeline on the embedded data (about 20 minutes on 2 CPU cores).
out: runs/demo
suite: metaworld
task: button-press-topdown
profile: cpu                    # configs/suites/metaworld/cpu.yaml: 112 px, 200-step horizon
pretrain_config: pretrain/cpu_stp
pretrain_overrides: []
random_arch: vit_tiny_patch16
demo_base_seed: null            # the protocol's demo_base_seed (far from the evaluation seeds)
# SuiteProtocol key=value for the demos and BC: the 10 demos, 5 episodes and two evaluation points of the
# README's documented table (the calibrated cpu profile has 50 demos, 10 episodes and the last epoch only)
protocol_overrides: [num_demos=10, episodes=5, bc_eval_every=50]
pretrain_data: []              # empty: the embedded default corpus
seeds: []                       # the protocol's base seeds
workers: 2
