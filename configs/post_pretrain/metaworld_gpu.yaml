# STP post-pre-training on metaworld demonstrations (STP paper Table 5: 50 epochs, 5 warm-up,
# effective batch 1024, 25 demos, frame interval 4). Start from any checkpoint load_encoder accepts:
#   stp post-pretrain --suite metaworld --profile gpu --init STP_ViT-B.pth --data DEMOS_ROOT
_base_: ../pretrain/gpu_stp.yaml
data:
  frame_interval: 4
  sampling: fixed
  frames_per_sample: 1
batch_size: 256
effective_batch_size: 1024
epochs: 50
optim:
  warmup_epochs: 5
checkpoint_every: 200
preview_every: 200
run_dir: runs/post_pretrain/metaworld_gpu
