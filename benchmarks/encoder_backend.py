"""Frozen-encoder inference backends on a CPU without bf16: eager torch vs channels-last, torch.compile, onnxruntime.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/encoder_backend.py [--sizes tiny base] [--rollout-steps 40]

What evaluation runs for every demo frame and rollout step (eval.features.encode_frames: preprocess
uint8 frames, encode, [CLS] float32), fp32, one torch / onnxruntime thread (a rollout worker's), on
random-init encoders: ViT-tiny/16 at 112 px (batch 1 = the reference loop, 3 = the toolkit's batch
for 5 episodes on 2 workers, 64 = demo embedding) and ViT-B/16 at 224 px (batch 1 and 4: few frames,
each ~0.2 s). Backends, built from the same module:
  torch          eager, the toolkit's path (the baseline);
  channels_last  the module and its input in torch.channels_last (only the patch-embedding conv
                 sees the layout; the blocks are linear layers);
  compile        torch.compile(backbone) with inductor for inference (freezing on: weights folded
                 as constants; dynamic=False), compiled by the first call of each batch size (its
                 compile time printed; minutes on a loaded 2-core machine, so only at the
                 rollout batches `--compile-batches`);
  onnx           torch.onnx.export (dynamic batch) -> onnxruntime CPUExecutionProvider, graph
                 optimisations on, one intra-op and one inter-op thread (export time printed).
The backends are timed interleaved (each measurement the best of `--repeats` calls), so the
machine's load hits them alike; per backend: CPU ms per frame (time.process_time, what the call
costs whatever share of a core the machine gives it) and wall ms per frame, each with its speed-up
over eager, and the smallest cosine similarity of a frame's features with eager's. Then a short rollout: the reference-style
loop of benchmarks/rollout.py (one MetaWorld drawer-open env, the toolkit's render settings, one
encoder call per step) with each backend's ViT-tiny in turn, steps/s and ratio to eager.
Adoption rule (issue 28): >= 1.5x per frame at cosine >= 0.9999 for both encoders.
"""

from __future__ import annotations

import argparse
import copy
import io
import os
import platform
import time

import numpy as np
import torch
import torch.nn.functional as F

from stp.formats.random_init import random_encoder

PROFILES = {"tiny": ("vit_tiny_patch16", 112, (1, 3, 64)), "base": ("vit_base_patch16", 224, (1, 4))}


class OnnxBackbone:
    """A backbone exported to ONNX, run by onnxruntime on one thread: (B, 3, H, W) float32 -> (B, D)."""

    def __init__(self, backbone: torch.nn.Module, image_size: int):
        import onnxruntime as ort

        buffer = io.BytesIO()
        example = torch.zeros(2, 3, image_size, image_size)
        torch.onnx.export(backbone, (example,), buffer, input_names=["images"], output_names=["features"],
                          dynamic_axes={"images": {0: "batch"}, "features": {0: "batch"}}, dynamo=False)
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])
        self.version = ort.__version__

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.session.run(None, {"images": images.contiguous().numpy()})[0])


def backends(encoder) -> tuple[dict, dict]:
    """name -> callable((B, 3, H, W) normalised float32) -> (B, D) float32, and name -> setup seconds."""
    backbone = encoder.backbone
    channels_last = copy.deepcopy(backbone).to(memory_format=torch.channels_last)
    start = time.perf_counter()
    import torch._inductor.config as inductor_config

    inductor_config.freezing = True  # inference: parameters become constants the compiler can fold and pre-pack
    compiled = torch.compile(backbone, dynamic=False)
    made = {"torch": backbone, "channels_last": lambda x: channels_last(x.contiguous(memory_format=torch.channels_last)),
            "compile": compiled}
    setup = {"torch": 0.0, "channels_last": 0.0, "compile": time.perf_counter() - start}
    try:
        start = time.perf_counter()
        made["onnx"] = OnnxBackbone(backbone, encoder.image_size)
        setup["onnx"] = time.perf_counter() - start
    except ImportError as error:
        print(f"onnx: not measured ({error})")
    return made, setup


def per_frame(made: dict, encoder, batch: int, repeats: int) -> tuple[dict, dict, dict, dict]:
    """Per backend: best CPU seconds per frame, best wall seconds per frame, min cosine to eager, first-call wall
    seconds (compile's compile time). CPU time (time.process_time: every thread of this process) is what a call
    costs whatever share of a core a loaded machine gives it; wall time is what it took here."""
    frames = np.random.default_rng(batch).integers(0, 256, (batch, encoder.image_size, encoder.image_size, 3), dtype=np.uint8)
    first, features = {}, {}
    cpu, wall = {name: float("inf") for name in made}, {name: float("inf") for name in made}
    with torch.inference_mode():
        for name, run in made.items():
            start = time.perf_counter()
            features[name] = run(encoder.preprocess(frames)).float()
            first[name] = time.perf_counter() - start
        for _ in range(repeats):
            for name, run in made.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                run(encoder.preprocess(frames))
                cpu[name] = min(cpu[name], time.process_time() - start_cpu)
                wall[name] = min(wall[name], time.perf_counter() - start)
    cosine = {name: F.cosine_similarity(features[name], features["torch"]).min().item() for name in made}
    return ({name: seconds / batch for name, seconds in cpu.items()}, {name: seconds / batch for name, seconds in wall.items()},
            cosine, first)


class BackendEncoder:
    """An Encoder's preprocessing in front of another backend's backbone (what reference_loop calls)."""

    def __init__(self, encoder, run):
        self.preprocess, self.run = encoder.preprocess, run

    def __call__(self, images):
        return self.run(images).float()


def rollout(made: dict, encoder, steps: int, rounds: int) -> dict:
    """Steps/s of the reference-style loop (toolkit render, 1 env) per backend, best of `rounds` interleaved rounds."""
    from rollout import reference_loop  # benchmarks/rollout.py (on sys.path; it sets up headless rendering)
    from eval.policy import make_policy
    from eval.rollout import EnvSpec, episode_seeds
    from eval.suites.base import RenderConfig, get_suite

    protocol = get_suite("metaworld").protocol("cpu")
    spec = EnvSpec("metaworld", "drawer-open", tuple(protocol.cameras), protocol.image_size, RenderConfig())
    with get_suite("metaworld").make_env(spec.task, cameras=(), image_size=spec.image_size) as env:
        action_dim, proprio_dim = env.action_dim, len(env.reset(100).proprio)
    torch.manual_seed(0)
    k = protocol.history_window
    policy = make_policy(protocol.bc_policy, k * encoder.embed_dim * len(spec.cameras) + proprio_dim, action_dim).eval()
    rates = {name: 0.0 for name in made}
    for _ in range(rounds):
        for name, run in made.items():
            done, seconds = reference_loop(BackendEncoder(encoder, run), policy, spec, episode_seeds(100, 1), steps, k, True)
            rates[name] = max(rates[name], done / seconds)
    return rates


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", default=list(PROFILES), choices=list(PROFILES))
    parser.add_argument("--repeats", type=int, default=10, help="calls per measurement; the fastest is timed")
    parser.add_argument("--rollout-steps", type=int, default=40, help="env steps per rollout round (0: no rollout)")
    parser.add_argument("--rollout-rounds", type=int, default=2)
    parser.add_argument("--compile-batches", nargs="*", type=int, default=[1, 3],
                        help="ViT-tiny batch sizes torch.compile is measured at (each compiles anew; ViT-B: none)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), platform.processor())
    print(f"machine: {cpu}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start; torch {torch.__version__}, "
          "fp32, 1 thread")
    tiny = None
    for size in args.sizes:
        arch, image_size, batches = PROFILES[size]
        encoder = random_encoder(arch, image_size)
        made, setup = backends(encoder)
        print(f"\n{arch} at {image_size} px: setup {', '.join(f'{n} {s:.1f} s' for n, s in setup.items() if s)}")
        print(f"  {'batch':>5} {'backend':<14} {'CPU ms/frame':>12} {'vs torch':>9} {'wall ms/frame':>13} {'vs torch':>9} "
              f"{'min cosine':>11} {'first call s':>12}")
        for batch in batches:
            chosen = {name: run for name, run in made.items()
                      if name != "compile" or (size == "tiny" and batch in args.compile_batches)}
            cpu, wall, cosine, first = per_frame(chosen, encoder, batch, args.repeats if size == "tiny" else max(2, args.repeats // 3))
            for name in chosen:
                print(f"  {batch:>5} {name:<14} {1e3 * cpu[name]:12.2f} {cpu['torch'] / cpu[name]:8.2f}x {1e3 * wall[name]:13.2f} "
                      f"{wall['torch'] / wall[name]:8.2f}x {cosine[name]:11.7f} {first[name]:12.2f}")
        if size == "tiny":
            tiny = ({name: run for name, run in made.items() if name != "compile" or 1 in args.compile_batches}, encoder)
    if tiny and args.rollout_steps:
        rates = rollout(*tiny, args.rollout_steps, args.rollout_rounds)
        print(f"\nshort rollout (reference-style loop, metaworld drawer-open, render-v2, 1 env, ViT-tiny/16 112 px, "
              f"{args.rollout_steps} steps, best of {args.rollout_rounds} interleaved rounds):")
        for name, rate in rates.items():
            print(f"  {name:<14} {rate:7.1f} steps/s  {rate / rates['torch']:.2f}x torch")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
