"""MaskViT speed and memory: iterative vs autoregressive decoding, windowed vs full attention.

A 16-frame clip with 1 context frame, 16 x 16 tokens per frame (N = 4096, 3840 to predict),
K = 1024, as in the paper's BAIR setting, on a narrow model that fits a CPU (--dim, --depth).

1. Decoding: forward passes and wall-clock of iterative decoding (--steps, the paper's BAIR value 24)
   vs autoregressive decoding of the same model (one pass per token, 3840). The AR wall-clock is
   measured on --ar-passes passes and extrapolated linearly to 3840 (printed as such).
2. Training step (forward + backward + AdamW step, batch --batch): windowed (1x16x16 + 16x4x4),
   full self-attention in every layer, and full attention with gradient checkpointing (per
   MaskViT block), which is how the paper trained it (Table 2b: 16.4 GB full vs 7.0 GB windowed,
   2.34x; the paper does not say whether its windowed runs checkpointed, so both are measured).
   Peak memory as Table 2b counts it: the peak of one training step over what is live
   before it (weights, gradients, optimizer state and the relative-position index caches, all
   built by a warm-up step first). On CUDA torch.cuda.max_memory_allocated; on CPU the peak
   resident set of a fresh child process (Linux VmHWM, reset through /proc/self/clear_refs after
   the warm-up) minus its resident set before the step. Table 2b's GB are whole-training memory;
   `state_mb` adds the model state (fp32 weights, gradients and AdamW's two moments: 16 bytes per
   parameter) to give the comparable total.
All variants run in the same invocation; ratios are printed.

    .venv/bin/python benchmarks/maskvit_speed.py              # CPU defaults
    .venv/bin/python benchmarks/maskvit_speed.py --device cuda --dim 768 --depth 6
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import re
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maskvit.decode import autoregressive_decode, iterative_decode  # noqa: E402
from maskvit.model import MaskViT, MaskViTConfig  # noqa: E402

T, GRID, K = 16, 16, 1024


def build(attention: str, dim: int, depth: int, heads: int, device: str, grad_checkpointing: bool = False) -> MaskViT:
    torch.manual_seed(0)
    cfg = MaskViTConfig(codebook_size=K, frames=T, grid=GRID, embed_dim=dim, depth=depth, num_heads=heads,
                        spatial_window=(1, GRID, GRID), spatiotemporal_window=(T, 4, 4), attention=attention, context_frames=1,
                        grad_checkpointing=grad_checkpointing)
    return MaskViT(cfg).to(device)


def resident_bytes(key: str) -> int:
    """VmRSS (now) or VmHWM (peak since the last reset) of this process, from /proc/self/status."""
    return int(re.search(rf"{key}:\s+(\d+) kB", Path("/proc/self/status").read_text()).group(1)) * 1024


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def decoding(args) -> dict:
    model = build("window", args.dim, args.depth, args.heads, args.device).eval()
    tokens = torch.randint(0, K, (1, T, GRID, GRID), device=args.device)
    start = model._masked_video(tokens).reshape(1, -1)
    n_unknown = int((start == model.mask_id).sum())
    logits_fn = lambda flat: model.logits(flat.reshape(1, T, GRID, GRID)).reshape(1, T * GRID * GRID, -1)  # noqa: E731
    with torch.no_grad():
        logits_fn(start)  # warm-up
        sync(args.device)
        t0 = time.perf_counter()
        _, info = iterative_decode(logits_fn, start, model.mask_id, steps=args.steps, schedule="square", temperature=4.5)
        sync(args.device)
        it_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, ar_info = autoregressive_decode(logits_fn, start, model.mask_id, max_passes=args.ar_passes)
        sync(args.device)
        ar_measured = time.perf_counter() - t0
    ar_s = ar_measured / ar_info["forward_passes"] * n_unknown
    return {
        "iterative_passes": info["forward_passes"], "autoregressive_passes": n_unknown,
        "pass_ratio": n_unknown / info["forward_passes"], "iterative_s": it_s,
        "autoregressive_s_extrapolated": ar_s, "autoregressive_passes_timed": ar_info["forward_passes"],
        "wall_ratio": ar_s / it_s,
    }


VARIANTS = {"window": ("window", False), "window_checkpointed": ("window", True), "full": ("full", False),
            "full_checkpointed": ("full", True)}


def train_step(variant: str, args, repeats: int) -> tuple[float, int, int]:
    """(seconds per step, peak bytes of one step over what is live before it, model-state bytes) of forward + backward + AdamW."""
    attention, checkpointed = VARIANTS[variant]
    model = build(attention, args.dim, args.depth, args.heads, args.device, checkpointed)
    batch = {"tokens": torch.randint(0, K, (args.batch, T, GRID, GRID), device=args.device)}
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step():
        out = model(batch)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()

    step()  # warm-up: gradients, optimizer state and the relative-position index caches exist from here on
    sync(args.device)
    if args.device == "cuda":
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
    else:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current resident set
        base = resident_bytes("VmRSS")
    t0 = time.perf_counter()
    for _ in range(repeats):
        step()
    sync(args.device)
    seconds = (time.perf_counter() - t0) / repeats
    peak = (torch.cuda.max_memory_allocated() if args.device == "cuda" else resident_bytes("VmHWM")) - base
    return seconds, peak, 16 * sum(p.numel() for p in model.parameters())


def _child(variant: str, args, queue) -> None:
    torch.set_num_threads(args.threads)
    queue.put(train_step(variant, args, args.repeats))


def attention_variants(args) -> dict:
    results = {}
    for variant in args.variants:
        if args.device == "cuda":
            seconds, peak, state = train_step(variant, args, args.repeats)
        else:  # a fresh process per variant: nothing of another variant stays resident
            ctx = mp.get_context("spawn")
            queue = ctx.Queue()
            proc = ctx.Process(target=_child, args=(variant, args, queue))
            proc.start()
            seconds, peak, state = queue.get()
            proc.join()
        results[variant] = {"step_s": seconds, "peak_mb": peak / 2**20, "state_mb": state / 2**20, "total_mb": (peak + state) / 2**20}
    for variant in [v for v in ("window_checkpointed", "full", "full_checkpointed") if v in results and "window" in results]:
        for key in ("peak", "total"):
            results[f"{key}_ratio_{variant}_over_window"] = results[variant][f"{key}_mb"] / max(results["window"][f"{key}_mb"], 1e-9)
        results[f"time_ratio_{variant}_over_window"] = results[variant]["step_s"] / results["window"]["step_s"]
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dim", type=int, default=64)
    parser.add_argument("--depth", type=int, default=2)
    parser.add_argument("--heads", type=int, default=4)
    parser.add_argument("--steps", type=int, default=24, help="iterative decoding steps (paper, BAIR: 24)")
    parser.add_argument("--ar-passes", type=int, default=8, help="autoregressive passes timed, then extrapolated")
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=1, help="measured training steps per variant (after one warm-up step)")
    parser.add_argument("--skip-decoding", action="store_true", help="only the training-step comparison")
    parser.add_argument("--variants", nargs="+", default=["window", "full", "full_checkpointed"], choices=list(VARIANTS),
                        help="training-step variants to measure")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"MaskViT benchmark: {T} frames x {GRID}x{GRID} tokens, 1 context frame, K={K}, dim {args.dim}, "
          f"depth {args.depth} blocks, {args.heads} heads, device {args.device}, {args.threads} thread(s)")
    dec = None
    if not args.skip_decoding:
        dec = decoding(args)
        print(f"decoding: iterative {dec['iterative_passes']} passes {dec['iterative_s']:.2f} s | autoregressive "
              f"{dec['autoregressive_passes']} passes {dec['autoregressive_s_extrapolated']:.1f} s "
              f"(extrapolated from {dec['autoregressive_passes_timed']} timed passes)")
        print(f"  forward-pass ratio {dec['pass_ratio']:.0f}x (paper: 160x), wall-clock ratio {dec['wall_ratio']:.0f}x")
    att = attention_variants(args)
    print(f"training step (batch {args.batch}): time, peak memory over the live state before the step, + model state = total")
    for variant in args.variants:
        r = att[variant]
        print(f"  {variant:18s} {r['step_s']:7.2f} s  {r['peak_mb']:7.0f} MB + {r['state_mb']:6.0f} MB = {r['total_mb']:7.0f} MB")
    for variant in ("window_checkpointed", "full_checkpointed", "full"):
        if f"time_ratio_{variant}_over_window" in att:
            print(f"  {variant} / window: step peak {att[f'peak_ratio_{variant}_over_window']:.2f}x, total "
                  f"{att[f'total_ratio_{variant}_over_window']:.2f}x, time {att[f'time_ratio_{variant}_over_window']:.2f}x")
    print("  (paper, Table 2b, BAIR at 768 dim, full attention with gradient checkpointing / 16x4x4 windows: "
          "16.4 / 7.0 GB = 2.34x, 40.3 / 12.5 h = 3.2x)")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "decoding": dec, "attention": att}, indent=2))


if __name__ == "__main__":
    main()
