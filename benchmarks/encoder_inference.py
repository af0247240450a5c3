"""Frozen-encoder inference, fp32 vs bf16: images per second of `eval.features.encode_frames`.

What evaluation runs for every demo frame and every rollout step: preprocess uint8 frames, encode,
[CLS] features in float32. `Encoder.set_precision("bf16")` is what `amp: auto` picks on CUDA and on
CPUs with AMX / AVX512-BF16 (stp.precision). The two precisions are timed interleaved on the same
frames (best of `--repeats`), and the script prints the speed-up and the smallest cosine similarity
between a frame's bf16 and fp32 features.

    python benchmarks/encoder_inference.py                       # ViT-tiny/16 at 112 px, ViT-B/16 at 224 px
    python benchmarks/encoder_inference.py --device cuda --batch-size 256
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

from eval.features import encode_frames
from stp.formats.random_init import random_encoder
from stp.precision import describe_device

PROFILES = {"tiny": ("vit_tiny_patch16", 112, 64), "base": ("vit_base_patch16", 224, 16)}  # arch, image, batch


def time_encode(encoder, frames, batch_size: int, steps: int) -> tuple[float, torch.Tensor]:
    """(seconds per image, features) of `steps` passes over `frames`, after one warm-up pass."""
    features = encode_frames(encoder, frames, batch_size)
    sync = torch.cuda.synchronize if frames.is_cuda else (lambda: None)
    sync()
    start = time.perf_counter()
    for _ in range(steps):
        encode_frames(encoder, frames, batch_size)
    sync()
    return (time.perf_counter() - start) / (steps * len(frames)), features


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", default=["tiny", "base"], choices=list(PROFILES))
    parser.add_argument("--steps", type=int, default=2, help="passes over the frames per measurement")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--batch-size", type=int, default=None, help="frames per encoder call (default: the profile's)")
    parser.add_argument("--image-size", type=int, default=None, help="instead of the profile's (smoke runs)")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    print(f"device {describe_device(device)}, threads {torch.get_num_threads()}, torch {torch.__version__}")
    print(f"{'encoder':<18} {'img':>4} {'batch':>5} {'fp32 img/s':>11} {'bf16 img/s':>11} {'bf16 / fp32':>12} {'min cosine':>11}")
    for size in args.sizes:
        arch, image_size, batch_size = PROFILES[size]
        image_size, batch_size = args.image_size or image_size, args.batch_size or batch_size
        encoder = random_encoder(arch, image_size).to(device)
        generator = torch.Generator().manual_seed(0)
        frames = torch.randint(0, 256, (batch_size, image_size, image_size, 3), dtype=torch.uint8, generator=generator).to(device)
        timings: dict[str, list[float]] = {"fp32": [], "bf16": []}
        features = {}
        for _ in range(args.repeats):
            for precision in timings:
                encoder.set_precision(precision)
                seconds, features[precision] = time_encode(encoder, frames, batch_size, args.steps)
                timings[precision].append(seconds)
        fp32, bf16 = min(timings["fp32"]), min(timings["bf16"])
        cosine = F.cosine_similarity(features["bf16"], features["fp32"]).min().item()
        print(f"{arch:<18} {image_size:>4} {batch_size:>5} {1 / fp32:>11.1f} {1 / bf16:>11.1f} {fp32 / bf16:>11.2f}x {cosine:>11.6f}")


if __name__ == "__main__":
    main()
