# The benchmark's tiny MAE: single frames at 75% masking, norm-pix loss.
_base_: bench_stp_mae_shared.yaml
model:
  name: mae_vit_tiny_patch8
  kwargs:
    mask_ratio: 0.75
    decoder_embed_dim: 128
    decoder_depth: 2
    decoder_num_heads: 4
data:
  num_frames: 1
batch_size: 64          # frames: STP's 32 pairs
run_dir: runs/benchmark_cpu/pretrain/mae
