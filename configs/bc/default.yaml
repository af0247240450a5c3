# `stp bc`: behaviour cloning on a frozen encoder (eval/bc.py BCConfig). `encoder` and `demos` have no
# default: give them as --encoder / --demos or encoder=... demos=...; the protocol (demos, cameras,
# BC epochs, seeds, episodes) is configs/suites/{suite}/{profile}.yaml plus protocol_overrides.
out: runs/bc
suite: metaworld
profile: cpu
protocol_file: ""            # a SuiteProtocol YAML instead of the profile's
protocol_overrides: []       # SuiteProtocol key=value, e.g. [bc_epochs=10, episodes=2] (shortcut: --set)
tasks: []                    # default: the protocol's
seeds: []                    # base seeds; default: the protocol's
name: ""                     # encoder name in the results (default: from the checkpoint)
encoder_options: {}          # the encoder format's options (docs/encoders.md), e.g. {model: vit_small_patch14_reg4_dinov2, pool: cls}
videos: 0                    # save the first k episodes of the final evaluation as MP4 + a PNG grid under {out}/videos/
finetune: false
workers: 2                   # env worker processes for the rollouts (0: in this process)
threads: 1                   # torch threads for embedding and BC training (the policy depends on it; recorded)
cache_dir: ""                # embedding cache (default: $STP_CACHE/embeddings)
device: auto
amp: auto                    # frozen-encoder precision: auto (bf16 on CUDA and AMX / AVX512-BF16 CPUs, else fp32) | bf16 | fp16 | none
progress: true
