# MAE with the same encoder, data and schedule as gpu_stp: single frames, 75% masking, norm-pix loss,
# and MAE's own augmentation (facebookresearch/mae main_pretrain.py: RandomResizedCrop(224,
# scale=(0.2, 1.0), bicubic) + horizontal flip), not STP's (0.8, 1).
model:
  name: mae_vit_base_patch16
  kwargs:
    mask_ratio: 0.75
data:
  image_size: 224
  num_frames: 1
  frame_interval: 16
  sampling: released
  num_workers: 10
  augment:
    scale: [0.2, 1.0]   # MAE's reference crop scale
optim:
  base_lr: 1.5e-4
  min_lr: 0.0
  weight_decay: 0.05
  betas: [0.9, 0.95]
  warmup_epochs: 5
batch_size: 256
effective_batch_size: 4096
epochs: 50
amp: auto
checkpoint_every: 1000
keep_last: 3
log_every: 20
preview_every: 1000
run_dir: runs/pretrain/gpu_mae
