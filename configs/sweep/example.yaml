# An encoder comparison on MetaWorld's GPU protocol on a SLURM cluster (docs/evaluation.md, docs/encoders.md):
#   stp sweep --config sweep/example demos=demos/metaworld slurm.partition=gpu
# The weights files are yours (nothing is downloaded); paths are relative to where stp sweep runs.
_base_: default.yaml
out: runs/sweep_encoders
profile: gpu
executor: slurm
encoders:
  - {spec: checkpoints/stp_vitb16.pth, name: stp}
  - {spec: "vc1:checkpoints/vc1_vitl.pth", name: vc1-vitl}
  - {spec: "mvp:checkpoints/mae_pretrain_egosoup_vit_large_256.pth", name: mvp-vitl}
  - {spec: checkpoints/r3m_50/model.pt, name: r3m-rn50}
  - spec: "timm-model:checkpoints/dinov2_vitb14_reg4.safetensors"
    name: dinov2-vitb14-reg
    options: {model: vit_base_patch14_reg4_dinov2, image_size: 224, pool: cls}
  - spec: "timm-model:checkpoints/clip_vitb16.safetensors"
    name: clip-vitb16
    options: {model: vit_base_patch16_clip_224, pool: cls}
  - {spec: "random:vit_base_patch16", name: random}
slurm:
  partition: gpu
  time_min: 360
  setup: ["source .venv/bin/activate"]
