# The STP paper's ViT-B/16 recipe (Table 4): batch 4096 by accumulation, blr 1.5e-4, 50 epochs, 5 warm-up.
# Set the data sources on the command line: `stp pretrain --config pretrain/gpu_stp --data /data/ego4d_frames_manifest.csv@/data/frames`.
model:
  name: stp_vit_base_patch16
  kwargs:
    current_mask_ratio: 0.75
    future_mask_ratio: 0.95
    temporal_decoder: self_cross
    spatial_loss_weight: 1.0
    temporal_loss_weight: 1.0
    norm_pix_loss: true
data:
  image_size: 224
  num_frames: 2
  frame_interval: 16
  sampling: released
  num_workers: 10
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
run_dir: runs/pretrain/gpu_stp
