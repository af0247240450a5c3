"""MaskViT speed and memory: iterative vs autoregressive decoding, windowed vs full attention.

A 16-frame clip with 1 context frame, 16 x 16 tokens per frame (N = 4096, 3840 to predict),
K = 1024, as in the paper's BAIR setting, on a narrow model that fits a CPU (--dim, --depth).

1. Decoding: forward passes and wall-clock of iterative decoding (--steps, the paper's BAIR value 24)
   vs autoregressive decoding of the same model (one pass per token, 3840). The AR wall-clock is
   measured on --ar-passes passes and extrapolated linearly to 3840 (printed as such).
2. Training step (forward + backward, batch --batch): windowed (1x16x16 + 16x4x4) vs full
   self-attention in every layer. Peak memory: on CUDA torch.cuda.max_memory_allocated; on CPU the
   peak RSS increase of a fresh child process running only that step (resource.ru_maxrss).
Both members of each pair run in the same invocation; ratios are printed.

    .venv/bin/python benchmarks/maskvit_speed.py              # CPU defaults
    .venv/bin/python benchmarks/maskvit_speed.py --device cuda --dim 768 --depth 6
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maskvit.decode import autoregressive_decode, iterative_decode  # noqa: E402
from maskvit.model import MaskViT, MaskViTConfig  # noqa: E402

T, GRID, K = 16, 16, 1024


def build(attention: str, dim: int, depth: int, heads: int, device: str) -> MaskViT:
    torch.manual_seed(0)
    cfg = MaskViTConfig(codebook_size=K, frames=T, grid=GRID, embed_dim=dim, depth=depth, num_heads=heads,
                        spatial_window=(1, GRID, GRID), spatiotemporal_window=(T, 4, 4), attention=attention, context_frames=1)
    return MaskViT(cfg).to(device)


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


def train_step(attention: str, args, repeats: int) -> tuple[float, int]:
    """(seconds per step, peak bytes) of forward + backward."""
    model = build(attention, args.dim, args.depth, args.heads, args.device)
    batch = {"tokens": torch.randint(0, K, (args.batch, T, GRID, GRID), device=args.device)}
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step():
        out = model(batch)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()

    if args.device == "cuda":
        step()
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
    else:
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    for _ in range(repeats):
        step()
    sync(args.device)
    seconds = (time.perf_counter() - t0) / repeats
    if args.device == "cuda":
        peak = torch.cuda.max_memory_allocated() - base
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - base
    return seconds, peak


def _child(attention: str, args, queue) -> None:
    torch.set_num_threads(args.threads)
    queue.put(train_step(attention, args, args.repeats))


def attention_pair(args) -> dict:
    results = {}
    for attention in ("window", "full"):
        if args.device == "cuda":
            seconds, peak = train_step(attention, args, args.repeats)
        else:  # a fresh process per variant, so ru_maxrss is that step's own peak
            ctx = mp.get_context("spawn")
            queue = ctx.Queue()
            proc = ctx.Process(target=_child, args=(attention, args, queue))
            proc.start()
            seconds, peak = queue.get()
            proc.join()
        results[attention] = {"step_s": seconds, "peak_mb": peak / 2**20}
    results["memory_ratio_full_over_window"] = results["full"]["peak_mb"] / max(results["window"]["peak_mb"], 1e-9)
    results["time_ratio_full_over_window"] = results["full"]["step_s"] / results["window"]["step_s"]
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
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"MaskViT benchmark: {T} frames x {GRID}x{GRID} tokens, 1 context frame, K={K}, dim {args.dim}, "
          f"depth {args.depth} blocks, {args.heads} heads, device {args.device}, {args.threads} thread(s)")
    dec = decoding(args)
    print(f"decoding: iterative {dec['iterative_passes']} passes {dec['iterative_s']:.2f} s | autoregressive "
          f"{dec['autoregressive_passes']} passes {dec['autoregressive_s_extrapolated']:.1f} s "
          f"(extrapolated from {dec['autoregressive_passes_timed']} timed passes)")
    print(f"  forward-pass ratio {dec['pass_ratio']:.0f}x (paper: 160x), wall-clock ratio {dec['wall_ratio']:.0f}x")
    att = attention_pair(args)
    print(f"training step (batch {args.batch}): windowed {att['window']['step_s']:.2f} s, {att['window']['peak_mb']:.0f} MB | "
          f"full attention {att['full']['step_s']:.2f} s, {att['full']['peak_mb']:.0f} MB")
    print(f"  full / windowed: memory {att['memory_ratio_full_over_window']:.2f}x, time {att['time_ratio_full_over_window']:.2f}x "
          f"(paper, BAIR at 768 dim: 16.4 / 7.0 GB = 2.34x, 40.3 / 12.5 h = 3.2x)")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "decoding": dec, "attention": att}, indent=2))


if __name__ == "__main__":
    main()
