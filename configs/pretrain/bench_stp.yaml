# The benchmark's tiny STP: 75% of the current frame masked (49 of 196 patches visible), 95% of the future (9).
_base_: bench_stp_mae_shared.yaml
model:
  name: stp_vit_tiny_patch8
  kwargs:
    current_mask_ratio: 0.75
    future_mask_ratio: 0.95
    decoder_embed_dim: 128
    decoder_depth: 2
    decoder_num_heads: 4
data:
  num_frames: 2
batch_size: 32          # pairs: 64 frames per step
run_dir: runs/benchmark_cpu/pretrain/stp
