# CPU profile of post-pre-training on kitchen demonstrations: the tiny encoder, frame interval 4 (Table 5),
# a few hundred steps instead of 100 epochs at batch 128.
_base_: ../pretrain/cpu_stp.yaml
data:
  frame_interval: 4
  sampling: fixed
  frames_per_sample: 4
optim:
  warmup_steps: 10
max_steps: 150
checkpoint_every: 50
preview_every: 50
run_dir: runs/post_pretrain/kitchen_cpu
