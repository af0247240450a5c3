"""Training steps per second of MAE and STP with SDPA attention vs the reference's explicit attention.

The reference code (facebookresearch/mae, the released STP) computes softmax(QK^T)V explicitly; the
toolkit's blocks call torch's scaled_dot_product_attention. Both run here on the same model, batch and
machine, interleaved, and the script prints steps/s and the ratio.

    python benchmarks/pretrain_step.py                       # tiny at 112 px and base at 224 px, CPU
    python benchmarks/pretrain_step.py --sizes tiny --steps 5 --device cuda --amp bf16
"""

from __future__ import annotations

import argparse
import time

import torch

from stp.models import create_model

PROFILES = {  # size -> (image size, batch size)
    "tiny": (112, 32),
    "small": (112, 32),
    "base": (224, 8),
}


def time_steps(model, batch, optimizer, steps: int, amp: torch.dtype | None, device: torch.device) -> float:
    """Seconds per optimizer step (forward, backward, AdamW), after one warm-up step."""
    def one_step() -> None:
        with torch.autocast(device.type, dtype=amp or torch.float32, enabled=amp is not None):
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", default=["tiny", "base"], choices=list(PROFILES))
    parser.add_argument("--objectives", nargs="+", default=["mae", "stp"], choices=["mae", "stp"])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2, help="alternating SDPA / explicit measurements per pair")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--amp", default="none", choices=["none", "bf16"])
    parser.add_argument("--batch-size", type=int, default=None)
    args = parser.parse_args()
    device = torch.device(args.device)
    amp = torch.bfloat16 if args.amp == "bf16" else None
    print(f"device {device}, threads {torch.get_num_threads()}, amp {args.amp}, torch {torch.__version__}")
    print(f"{'model':<24} {'img':>4} {'batch':>5} {'SDPA steps/s':>13} {'explicit steps/s':>17} {'SDPA / explicit':>16}")
    for size in args.sizes:
        image_size, batch_size = PROFILES[size]
        batch_size = args.batch_size or batch_size
        for objective in args.objectives:
            torch.manual_seed(0)
            name = f"{objective}_vit_{size}_patch16"
            model = create_model(name, img_size=image_size).to(device)
            frames = torch.randn(batch_size, 2 if objective == "stp" else 1, 3, image_size, image_size, device=device)
            noise = torch.rand(batch_size, frames.shape[1], model.num_patches, device=device)
            batch = {"frames": frames, "mask_noise": noise}
            optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.95))
            timings = {True: [], False: []}
            for _ in range(args.repeats):
                for fused in (True, False):
                    model.set_fused_attention(fused)
                    timings[fused].append(time_steps(model, batch, optimizer, args.steps, amp, device))
            sdpa, explicit = min(timings[True]), min(timings[False])
            print(f"{name:<24} {image_size:>4} {batch_size:>5} {1 / sdpa:>13.3f} {1 / explicit:>17.3f} {explicit / sdpa:>15.2f}x")


if __name__ == "__main__":
    main()
