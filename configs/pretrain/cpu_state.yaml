# The positive control (stp/models/state.py): the CPU profile's tiny ViT at 112 px trained with supervision to
# regress the privileged state (observation.environment_state, standardised) from single frames. Same encoder,
# image size, batch and schedule as cpu_mae / cpu_stp, so only the objective differs. With no data sources it
# trains on the default corpus (MetaWorld tasks other than the evaluation tasks, corpus seeds 10000+, never an
# evaluation seed; its state is MetaWorld's 39-D observation). For another suite give its demos (demo seeds)
# and its state size, e.g. kitchen:
#   stp pretrain --config pretrain/cpu_state "data.sources=[{kind: lerobot, path: demos/kitchen/slide-cabinet}]" \
#     model.kwargs.state_dim=62
model:
  name: state_vit_tiny_patch16
  kwargs:
    state_dim: 39
data:
  image_size: 112
  num_frames: 1
  frame_interval: 8
  sampling: fixed
  frames_per_sample: 8
  num_workers: 2
  with_states: true
  augment:
    scale: [0.8, 1.0]
    hflip: 0.0   # a mirrored frame would show another state than the label
optim:
  base_lr: 1.5e-3
  warmup_steps: 30
batch_size: 32
max_steps: 400
amp: auto
threads: 1
checkpoint_every: 100
keep_last: 2
log_every: 10
preview_every: 100
run_dir: runs/pretrain/cpu_state
