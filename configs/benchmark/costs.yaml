# measured by `python -m eval.benchmark --config benchmark/cpu --measure-costs configs/benchmark/costs.yaml` on 2026-12-15 13:11 (Intel(R) Xeon(R) Processor, 2 CPU cores visible, Linux 6.18.44-fc-v2633, Python 3.12.1, torch 2.11.0+cu130), OMP_NUM_THREADS=1
encode_image: 0.0287568
metaworld_eval_step: 0.0366054
metaworld_demo_step: 0.0141999
dmcontrol_eval_step: 0.0312979
dmcontrol_demo_step: 0.0362337
kitchen_eval_step: 0.114576
kitchen_demo_step: 0.114398
metaworld_frame: 0.0254528
dmcontrol_frame: 0.00787116
kitchen_frame: 0.116511
pretrain_step_mae: 1.83983
pretrain_step_stp: 1.55406
