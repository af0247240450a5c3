"""Renderer settings per suite: cost, effect on frames, effect on embeddings; one table per suite.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/render_settings.py [--suites metaworld dmcontrol kitchen] [--states 6]

For each suite, one env per setting is built with that RenderConfig, reset (seed 100) and driven by
the same seeded random actions (5 steps between states); at each of `--states` states every env
draws the suite's first camera at 112 px (the CPU profile) in turn, so all settings see the same
states and the same machine load. Per setting:
ms per frame (mean over the states of the fastest of `--repeats` draws of the state, after a
warm-up frame), speed-up against the baseline (render-v1: shadows and reflections off, everything
else the model's own), the worst state's PSNR and the max |diff| of the frames against the
baseline's, and the cosine similarity of a random-init ViT-tiny/16's [CLS] at 112 px between the
setting's frame and the baseline's (mean, min). For scale, the last line gives that cosine between
baseline frames of consecutive states (what 5 control steps change).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np
import torch

from stp.env import setup_environment

setup_environment()  # headless rendering, before mujoco loads
from eval.suites.base import BASELINE_RENDER, RenderConfig, get_suite

SUITES = {"metaworld": ("drawer-open", "top_cap2"), "dmcontrol": ("reacher-hard", "0"), "kitchen": ("microwave", "left_cap")}
SETTINGS = {
    "baseline (render-v1)": BASELINE_RENDER,
    "msaa 0": replace(BASELINE_RENDER, multisamples=0),
    "msaa 2": replace(BASELINE_RENDER, multisamples=2),
    "skybox off": replace(BASELINE_RENDER, skybox=False),
    "textures off": replace(BASELINE_RENDER, textures=False),
    "meshes 25%": replace(BASELINE_RENDER, mesh_detail=0.25),
    "meshes 10%": replace(BASELINE_RENDER, mesh_detail=0.1),
    "the suite's choice (RenderConfig())": RenderConfig(),
    "shadows + reflections on (reference)": replace(BASELINE_RENDER, shadows=True, reflections=True),
}


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def rendered(suite: str, states: int, image_size: int, repeats: int) -> tuple[dict, dict]:
    """Per setting: the first camera's frames at `states` states of a seeded random-action episode, and ms
    per frame. One env per setting, all alive at once and drawn in turn at each state, so the machine's
    load changes every setting's timing alike."""
    task, camera = SUITES[suite]
    suite_ = get_suite(suite)
    envs = {name: suite_.make_env(task, cameras=(camera,), image_size=image_size, render=render) for name, render in SETTINGS.items()}
    frames = {name: [] for name in SETTINGS}
    seconds = {name: 0.0 for name in SETTINGS}
    rng = np.random.default_rng(0)
    try:
        for env in envs.values():
            np.random.seed(100)
            env.reset(100)
            env.render()  # warm-up: GL context, shaders, mesh upload
        for _ in range(states):
            for name, env in envs.items():
                times = []
                for _ in range(repeats):  # the same state drawn again: the least time is the least disturbed
                    start = time.perf_counter()
                    frame = env.render()[camera]
                    times.append(time.perf_counter() - start)
                frames[name].append(frame)
                seconds[name] += min(times)
            for _ in range(5):
                action = rng.uniform(envs[name].action_low, envs[name].action_high)
                for env in envs.values():
                    env.step(action)
    finally:
        for env in envs.values():
            env.close()
    return frames, {name: seconds[name] / states * 1e3 for name in SETTINGS}


def suite_table(suite: str, states: int, image_size: int, repeats: int, encoder) -> None:
    frames, ms_per_frame = rendered(suite, states, image_size, repeats)

    def embed(images):
        with torch.inference_mode():
            return encoder(encoder.preprocess(np.stack(images))).float()

    base_name = next(iter(SETTINGS))
    base_ms = ms_per_frame[base_name]
    base = embed(frames[base_name])
    task, camera = SUITES[suite]
    print(f"\n{suite} {task}, camera {camera}, {image_size} px, {states} states; baseline {base_ms:.1f} ms/frame")
    print(f"  {'setting':42s} {'ms/frame':>8s} {'speed-up':>8s} {'PSNR dB':>8s} {'max|d|':>6s} {'cos mean':>9s} {'cos min':>8s}")
    for name in SETTINGS:
        ms = ms_per_frame[name]
        p = min(psnr(a, b) for a, b in zip(frames[name], frames[base_name]))
        diff = max(int(np.abs(a.astype(int) - b.astype(int)).max()) for a, b in zip(frames[name], frames[base_name]))
        cos = torch.nn.functional.cosine_similarity(embed(frames[name]), base, dim=1)
        print(f"  {name:42s} {ms:8.1f} {base_ms / ms:7.2f}x {p:8.1f} {diff:6d} {cos.mean():9.5f} {cos.min():8.5f}")
    step_cos = torch.nn.functional.cosine_similarity(base[1:], base[:-1], dim=1)
    print(f"  (scale: baseline frames 5 control steps apart: cos mean {step_cos.mean():.5f}, min {step_cos.min():.5f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suites", nargs="+", default=list(SUITES), choices=list(SUITES))
    parser.add_argument("--states", type=int, default=6)
    parser.add_argument("--image-size", type=int, default=112)
    parser.add_argument("--repeats", type=int, default=3, help="draws of each state; the fastest is timed")
    args = parser.parse_args()
    from stp.formats.random_init import random_encoder

    torch.set_num_threads(1)
    encoder = random_encoder("vit_tiny_patch16", 112)
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; PSNR: the worst state; "
          f"cos: random-init ViT-tiny/16 [CLS] at 112 px vs the baseline's")
    for suite in args.suites:
        suite_table(suite, args.states, args.image_size, args.repeats, encoder)


if __name__ == "__main__":
    main()
