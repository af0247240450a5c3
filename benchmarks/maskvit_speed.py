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
   the warm-up) minus its resident set before the step, in a child started with
   MALLOC_MMAP_THRESHOLD_=131072: every allocation of 128 KiB or more is its own mmap, returned to
   the system when freed, so the resident set before the step is what is live and the peak is the
   step's own (with glibc's default dynamic threshold, memory the warm-up freed stays in the heap
   and is reused unseen: repeated runs gave ratios from 0.64 to 4.54). That setting makes a step
   ~2x slower (page faults), so the time comes from another fresh child with the defaults. Table 2b's GB are whole-training
   memory; `state_mb` adds the model state (fp32 weights, gradients and AdamW's two moments: 16
   bytes per parameter) to give the comparable total.
   Each variant runs in `--runs` fresh processes (variants interleaved, so the machine's load hits
   them alike); each figure is the median over the runs, with the min and max.
All variants run in the same invocation; ratios (of the medians) are printed. `--table RECORDS.json`
prints the markdown table of a `--json` record (what docs/maskvit.md shows).

    .venv/bin/python benchmarks/maskvit_speed.py              # CPU defaults
    .venv/bin/python benchmarks/maskvit_speed.py --device cuda --dim 768 --depth 6
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import re
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from maskvit.decode import autoregressive_decode, iterative_decode  # noqa: E402
from maskvit.model import MaskViT, MaskViTConfig  # noqa: E402

T, GRID, K = 16, 16, 1024
MMAP_THRESHOLD = 131072  # bytes: glibc serves allocations from here up by mmap (and munmap on free)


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


def train_step(variant: str, args, repeats: int, memory: bool = True) -> tuple[float, int, int]:
    """(seconds per step, peak bytes of one step over what is live before it, model-state bytes) of forward + backward + AdamW.

    After a warm-up step, `repeats` timed steps, then (with `memory`) one step whose peak is measured. On CPU the
    peak is only trustworthy in a process started with MALLOC_MMAP_THRESHOLD_ (measure_in_child), whose steps
    are ~2x slower through page faults: there the timing is not used."""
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
    t0 = time.perf_counter()
    for _ in range(repeats):
        step()
    sync(args.device)
    seconds = (time.perf_counter() - t0) / max(repeats, 1)
    peak = 0
    if memory and args.device == "cuda":
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        step()
        peak = torch.cuda.max_memory_allocated() - base
    elif memory:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current resident set
        base = resident_bytes("VmRSS")
        step()
        peak = resident_bytes("VmHWM") - base
    return seconds, peak, 16 * sum(p.numel() for p in model.parameters())


def _child(variant: str, args, repeats: int, memory: bool, queue) -> None:
    torch.set_num_threads(args.threads)
    queue.put(train_step(variant, args, repeats, memory))


def in_child(variant: str, args, repeats: int, memory: bool, environment: dict[str, str]) -> tuple[float, int, int]:
    """train_step in a fresh spawned process started with `environment` added: nothing of another run stays resident."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    previous = {key: os.environ.get(key) for key in environment}
    os.environ.update(environment)  # the child's glibc reads MALLOC_MMAP_THRESHOLD_ when it starts
    try:
        proc = ctx.Process(target=_child, args=(variant, args, repeats, memory, queue))
        proc.start()
    finally:
        for key, value in previous.items():
            if value is None:
                del os.environ[key]
            else:
                os.environ[key] = value
    result = queue.get()
    proc.join()
    return result


def measure_in_child(variant: str, args) -> tuple[float, int, int]:
    """(seconds per step from a child with the allocator's defaults, peak bytes from a child whose glibc maps every
    allocation >= 128 KiB on its own and unmaps it when freed, model-state bytes)."""
    seconds = float("nan")
    if not args.memory_only:
        seconds, _, _ = in_child(variant, args, args.repeats, False, {})
    _, peak, state = in_child(variant, args, 0, True, {"MALLOC_MMAP_THRESHOLD_": str(MMAP_THRESHOLD)})
    return seconds, peak, state


def summary(values: list[float]) -> dict | None:
    """Median, min, max and the values of repeated runs (None where they were not measured: NaN)."""
    if any(v != v for v in values):
        return None
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "runs": values}


def attention_variants(args) -> dict:
    runs: dict[str, list[tuple[float, int, int]]] = {v: [] for v in args.variants}
    for run in range(args.runs):
        for variant in args.variants:  # interleaved: run r of every variant, then run r + 1
            runs[variant].append(train_step(variant, args, args.repeats) if args.device == "cuda" else measure_in_child(variant, args))
            seconds, peak, _ = runs[variant][-1]
            print(f"  run {run + 1}/{args.runs} {variant:18s} {seconds:7.2f} s  {peak / 2**20:7.0f} MB", flush=True)
    results = {}
    for variant, measured in runs.items():
        state = measured[0][2] / 2**20
        results[variant] = {"step_s": summary([m[0] for m in measured]), "peak_mb": summary([m[1] / 2**20 for m in measured]),
                            "state_mb": state, "total_mb": summary([m[1] / 2**20 + state for m in measured])}
    for variant in [v for v in ("window_checkpointed", "full", "full_checkpointed") if v in results and "window" in results]:
        for key, field in (("peak", "peak_mb"), ("total", "total_mb"), ("time", "step_s")):
            if results[variant][field] is None:
                continue
            results[f"{key}_ratio_{variant}_over_window"] = results[variant][field]["median"] / max(results["window"][field]["median"], 1e-9)
    return results


LABELS = {"window": "windowed (1x16x16 + 16x4x4)", "window_checkpointed": "windowed, gradient checkpointing",
          "full": "full attention", "full_checkpointed": "full attention, gradient checkpointing"}


def markdown_table(record: dict) -> str:
    """The docs' table of one --json record: medians [min, max] over the runs."""
    args, att = record["args"], record["attention"]

    def cell(s: dict | None, unit: str, digits: int) -> str:
        if s is None:
            return "not timed"
        return f"{s['median']:.{digits}f} {unit} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"

    lines = [f"| training step, batch {args['batch']}, {args['dim']} dim, {args['depth']} blocks ({args['runs']} runs: median [min, max]) "
             "| step time | step peak | + model state | total |", "|---|---|---|---|---|"]
    for variant in args["variants"]:
        r = att[variant]
        lines.append(f"| {LABELS[variant]} | {cell(r['step_s'], 's', 2)} | {cell(r['peak_mb'], 'MB', 0)} | {r['state_mb']:.0f} MB "
                     f"| {cell(r['total_mb'], 'MB', 0)} |")
    ratios = [f"{v} / window: step peak {att[f'peak_ratio_{v}_over_window']:.2f}x, total {att[f'total_ratio_{v}_over_window']:.2f}x"
              + (f", time {att[f'time_ratio_{v}_over_window']:.2f}x" if f"time_ratio_{v}_over_window" in att else "") for v in ("window_checkpointed", "full", "full_checkpointed")
              if f"peak_ratio_{v}_over_window" in att]
    return "\n".join(lines + [""] + [f"- {r}" for r in ratios])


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
    parser.add_argument("--memory-only", action="store_true", help="CPU: no timing child (half the steps); times are NaN")
    parser.add_argument("--runs", type=int, default=3, help="fresh processes per variant; figures are their median")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, help="also write the results here")
    parser.add_argument("--table", default=None, metavar="RECORDS.json", help="print the markdown table of a --json record and exit")
    args = parser.parse_args()
    if args.table:
        print(markdown_table(json.loads(Path(args.table).read_text())))
        return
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
    print(f"training step (batch {args.batch}), median [min, max] of {args.runs} runs: time, peak memory over the live state "
          "before the step, + model state = total")
    for variant in args.variants:
        r = att[variant]
        timed = r["step_s"] or {"median": float("nan"), "min": float("nan"), "max": float("nan")}
        print(f"  {variant:18s} {timed['median']:7.2f} s [{timed['min']:.2f}, {timed['max']:.2f}]  "
              f"{r['peak_mb']['median']:7.0f} MB [{r['peak_mb']['min']:.0f}, {r['peak_mb']['max']:.0f}] + {r['state_mb']:6.0f} MB "
              f"= {r['total_mb']['median']:7.0f} MB")
    for variant in ("window_checkpointed", "full_checkpointed", "full"):
        if f"peak_ratio_{variant}_over_window" in att:
            print(f"  {variant} / window: step peak {att[f'peak_ratio_{variant}_over_window']:.2f}x, total "
                  f"{att[f'total_ratio_{variant}_over_window']:.2f}x, time {att.get(f'time_ratio_{variant}_over_window', float('nan')):.2f}x")
    print("  (paper, Table 2b, BAIR at 768 dim, full attention with gradient checkpointing / 16x4x4 windows: "
          "16.4 / 7.0 GB = 2.34x, 40.3 / 12.5 h = 3.2x)")
    if args.json:
        import platform
        machine = {"cpu": _cpu_name(), "cpus": os.cpu_count(), "torch": torch.__version__, "python": platform.python_version(),
                   "load_average_end": os.getloadavg()[0], "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                   "memory_method": f"VmHWM - VmRSS of a fresh child's step, MALLOC_MMAP_THRESHOLD_={MMAP_THRESHOLD}; time from a child with the defaults"}
        Path(args.json).write_text(json.dumps({"args": vars(args), "machine": machine, "decoding": dec, "attention": att}, indent=2) + "\n")


def _cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown"


if __name__ == "__main__":
    main()
