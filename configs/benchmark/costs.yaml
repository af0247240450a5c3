# measured by `python -m eval.benchmark --config benchmark/cpu --measure-costs configs/benchmark/costs.yaml` on 2026-12-15 13:08 (Intel(R) Xeon(R) Processor, 2 CPU cores visible, Linux 6.18.44-fc-v2633, Python 3.12.1, torch 2.11.0+cu130), OMP_NUM_THREADS=1
encode_image: 0.10737
metaworld_eval_step: 0.138349
metaworld_demo_step: 0.0632414
dmcontrol_eval_step: 0.117968
dmcontrol_demo_step: 0.122054
kitchen_eval_step: 0.48853
kitchen_demo_step: 0.585541
metaworld_frame: 0.101576
dmcontrol_frame: 0.0385274
kitchen_frame: 0.527054
pretrain_step_mae: 7.70667
pretrain_step_stp: 6.30795
