# measured by `python -m eval.benchmark --config benchmark/cpu --measure-costs configs/benchmark/costs.yaml` on 2026-12-15 15:05 (Intel(R) Xeon(R) Processor, 2 CPU cores visible, Linux 6.18.44-fc-v2633, Python 3.12.1, torch 2.11.0+cu130), OMP_NUM_THREADS=1
encode_image: 0.0113906
metaworld_eval_step: 0.0136451
metaworld_demo_step: 0.00459456
dmcontrol_eval_step: 0.0121399
dmcontrol_demo_step: 0.0263946
kitchen_eval_step: 0.0561533
kitchen_demo_step: 0.0656199
metaworld_frame: 0.00869366
dmcontrol_frame: 0.00283567
kitchen_frame: 0.0649008
pretrain_step_mae: 1.60267
pretrain_step_stp: 1.36943
