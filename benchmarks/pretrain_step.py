"""Pre-training steps per second: the toolkit's step in fp32 and bf16 against a reference-style step.

The reference-style step is what facebookresearch/mae and the released STP code run: fp32, the
explicit softmax(QK^T)V, and (STP) the two frames of a pair through the encoder in two passes. The
toolkit's step uses SDPA and (STP) one encoder pass over both frames (`STPViT.forward_pair_encoder`),
at fp32 and under bf16 autocast (what `amp: auto` picks on CUDA and on CPUs with AMX / AVX512-BF16,
stp.precision). Same weights, batch and masks for every variant, interleaved in one run; the script
prints steps/s and each variant's speed over the reference-style step (best of `--repeats`).

    python benchmarks/pretrain_step.py                                   # tiny at 112 px, CPU
    python benchmarks/pretrain_step.py --sizes base --steps 2 --repeats 1
    python benchmarks/pretrain_step.py --sizes base --device cuda --variants reference fp32 bf16 explicit-bf16
"""

from __future__ import annotations

import argparse
import time

import torch

from stp.models import create_model
from stp.precision import autocast, describe_device

PROFILES = {  # size -> (image size, batch size)
    "tiny": (112, 32),
    "small": (112, 32),
    "base": (224, 8),
}
# name -> (SDPA attention, one encoder pass for both frames, precision)
VARIANTS = {
    "reference": (False, False, "fp32"),
    "fp32": (True, True, "fp32"),
    "bf16": (True, True, "bf16"),
    "explicit-bf16": (False, True, "bf16"),
}


def time_steps(model, batch, optimizer, steps: int, precision: str, device: torch.device) -> float:
    """Seconds per optimizer step (forward, backward, AdamW), after one warm-up step."""
    def one_step() -> None:
        with autocast(precision, device):
            loss = model(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    one_step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
        one_step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - start) / steps


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", default=["tiny"], choices=list(PROFILES))
    parser.add_argument("--objectives", nargs="+", default=["stp", "mae"], choices=["mae", "stp"])
    parser.add_argument("--variants", nargs="+", default=["reference", "fp32", "bf16"], choices=list(VARIANTS))
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2, help="interleaved measurements of every variant")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--image-size", type=int, default=None, help="instead of the profile's (smoke runs)")
    parser.add_argument("--depth", type=int, default=None, help="encoder depth instead of the size's (smoke runs)")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    print(f"device {describe_device(device)}, threads {torch.get_num_threads()}, torch {torch.__version__}")
    print(f"{'model':<24} {'img':>4} {'batch':>5} {'variant':<14} {'attention':<9} {'encoder':<8} {'steps/s':>8} {'vs reference':>12}")
    for size in args.sizes:
        image_size, batch_size = PROFILES[size]
        image_size, batch_size = args.image_size or image_size, args.batch_size or batch_size
        for objective in args.objectives:
            torch.manual_seed(0)
            name = f"{objective}_vit_{size}_patch16"
            model = create_model(name, img_size=image_size, **({"depth": args.depth} if args.depth else {})).to(device)
            frames = torch.randn(batch_size, 2 if objective == "stp" else 1, 3, image_size, image_size, device=device)
            noise = torch.rand(batch_size, frames.shape[1], model.num_patches, device=device)
            batch = {"frames": frames, "mask_noise": noise}
            optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95))
            timings: dict[str, list[float]] = {variant: [] for variant in args.variants}
            for _ in range(args.repeats):
                for variant in args.variants:
                    fused, pair, precision = VARIANTS[variant]
                    model.set_fused_attention(fused)
                    model.pair_encoding = pair  # read by STPViT.forward only
                    timings[variant].append(time_steps(model, batch, optimizer, args.steps, precision, device))
            base = min(timings.get("reference", next(iter(timings.values()))))
            for variant, seconds in timings.items():
                fused, pair, precision = VARIANTS[variant]
                encoder = ("1 pass" if pair else "2 passes") if objective == "stp" else "-"
                attention = f"{'SDPA' if fused else 'explicit'}"
                print(f"{name:<24} {image_size:>4} {batch_size:>5} {variant:<14} {attention:<9} {encoder:<8} "
                      f"{1 / min(seconds):>8.3f} {base / min(seconds):>11.2f}x")


if __name__ == "__main__":
    main()
