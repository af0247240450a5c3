# `stp attention`: [CLS] attention maps as a PNG grid (eval/attention.py AttentionConfig). Give the
# encoders (--encoder, repeatable) and one image source: images, video + frames, dataset + frames, task.
encoders: []
labels: []
images: []
video: ""
dataset: ""
task: ""
frames: [0]
camera: null
suite: metaworld
seeds: [100, 101, 102, 103]
image_size: 224
encoder_image_size: null
layer: -1
mode: bicubic
alpha: 0.5
cmap: inferno         # perceptually uniform (dark: low, yellow: high)
out: runs/attention
