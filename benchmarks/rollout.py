"""Environment steps per second of the evaluation loop vs a reference-style loop, same run.

reference: one env in this process, shadows and reflections on (MuJoCo's defaults, as the
           reference benchmarks render), one encoder call per step (batch of 1), history fusion
           and policy per step: the CortexBench / R3M evaluation loop.
ours:      eval.rollout.EnvPool: `--workers` env processes, every running episode's frame encoded
           in ONE batch per step, shadows and reflections off (the protocol's render settings).
Also shown: each loop with the other render setting, to separate the renderer's share of the
speed-up from the loop's.
Same encoder (random-init ViT, or --checkpoint), same policy, task, image size and seeds.
Torch runs with one thread in both loops (more threads are slower on a shared 2-core machine).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/rollout.py [--episodes 4 --horizon 50 --workers 2]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

import eval  # noqa: F401  (headless rendering)
from eval.features import History, policy_inputs
from eval.policy import make_policy
from eval.rollout import EnvPool, EnvSpec, PolicyAgent, episode_seeds
from eval.suites.base import RenderConfig, get_suite


def reference_loop(encoder, policy, spec: EnvSpec, seeds, horizon: int, k: int) -> tuple[int, float]:
    """One env, one encoder call per step: (env steps, seconds)."""
    env = get_suite(spec.suite).make_env(spec.task, cameras=spec.cameras, image_size=spec.image_size, render=spec.render)
    steps, start = 0, time.perf_counter()
    try:
        with torch.inference_mode():
            for seed in seeds:
                np.random.seed(seed)
                obs = env.reset(seed)
                history = History(k)
                windows = history.reset([encoder(encoder.preprocess(obs.images[c])) for c in spec.cameras])
                for _ in range(horizon):
                    action = policy(policy_inputs(windows, torch.from_numpy(obs.proprio)[None])).numpy()[0]
                    obs, _, done, _ = env.step(action)
                    steps += 1
                    if done:
                        break
                    windows = history.push([encoder(encoder.preprocess(obs.images[c])) for c in spec.cameras])
    finally:
        env.close()
    return steps, time.perf_counter() - start


def pool_loop(encoder, policy, spec: EnvSpec, seeds, horizon: int, k: int, workers: int) -> tuple[int, float, float]:
    """Our loop: (env steps, seconds of the evaluation, seconds to start the workers)."""
    start = time.perf_counter()
    with EnvPool(spec, workers) as pool:
        startup = time.perf_counter() - start
        agent = PolicyAgent(encoder, policy, spec.cameras, k, use_proprio=True)
        start = time.perf_counter()
        results = pool.evaluate(agent, seeds, horizon)
        seconds = time.perf_counter() - start
    return sum(r.length for r in results), seconds, startup


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="drawer-open")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--horizon", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=112, help="render size (the CPU profile's)")
    parser.add_argument("--arch", default="vit_tiny_patch16")
    parser.add_argument("--encoder-size", type=int, default=112, help="random-init encoder input size")
    parser.add_argument("--checkpoint", default=None, help="an encoder checkpoint instead of a random-init one")
    args = parser.parse_args()

    from stp import load_encoder

    torch.set_num_threads(1)
    encoder = load_encoder(args.checkpoint or f"random:{args.arch}:{args.encoder_size}")
    k = 3
    torch.manual_seed(0)
    policy = make_policy("mlp3_relu", k * encoder.embed_dim + 4, 4).eval()
    seeds = episode_seeds(100, args.episodes)
    shadows = RenderConfig(shadows=True, reflections=True)
    reference = EnvSpec("metaworld", args.task, ("top_cap2",), args.image_size, shadows)
    ours = EnvSpec("metaworld", args.task, ("top_cap2",), args.image_size, RenderConfig())

    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; torch {torch.__version__}, 1 thread")
    print(f"task {args.task}, {args.episodes} episodes x {args.horizon} steps, {args.image_size} px top_cap2, "
          f"encoder {encoder.name} at {encoder.image_size} px (D={encoder.embed_dim}), history 3, mlp3_relu")
    ref_steps, ref_seconds = reference_loop(encoder, policy, reference, seeds, args.horizon, k)
    ref_rate = ref_steps / ref_seconds
    print(f"reference loop, shadows on  (1 env, 1 encoder call/step): {ref_rate:7.1f} steps/s  ({ref_steps} steps, {ref_seconds:.1f} s)")
    steps, seconds = reference_loop(encoder, policy, ours, seeds, args.horizon, k)
    ref_off_rate = steps / seconds
    print(f"reference loop, shadows off (1 env, 1 encoder call/step): {ref_off_rate:7.1f} steps/s  ({steps} steps, {seconds:.1f} s)"
          f"  ratio {ref_off_rate / ref_rate:.2f}x")
    for label, spec, same_render in (("shadows on ", reference, ref_rate), ("shadows off", ours, ref_off_rate)):
        steps, seconds, startup = pool_loop(encoder, policy, spec, seeds, args.horizon, k, args.workers)
        rate = steps / seconds
        print(f"ours, {label} ({args.workers} workers, batched encoder): {rate:7.1f} steps/s  ({steps} steps, {seconds:.1f} s; "
              f"worker start {startup:.1f} s)  ratio {rate / ref_rate:.2f}x (loop alone, same render: {rate / same_render:.2f}x)")

if __name__ == "__main__":
    main()
