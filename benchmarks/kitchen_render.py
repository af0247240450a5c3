"""Franka-Kitchen rendering cost: ms per frame of render-v1 (shadows and reflections off), the kitchen's render-v2 choice, and shadows on.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/kitchen_render.py [--size 112] [--frames 10]

Both suite views (left_cap, right_cap) of one env, the same state rendered again (physics
excluded); ratios are against the render-v1 baseline run in the same process. Every setting
separately: benchmarks/render_settings.py.
"""

from __future__ import annotations

import argparse
import time

from stp.env import setup_environment  # noqa: E402

setup_environment()  # headless rendering, before mujoco loads

from dataclasses import replace  # noqa: E402

from eval.suites.base import BASELINE_RENDER, RenderConfig  # noqa: E402
from eval.suites.kitchen import CAMERAS, KitchenTaskEnv  # noqa: E402


def ms_per_frame(size: int, frames: int, render: RenderConfig) -> float:
    with KitchenTaskEnv("microwave", cameras=CAMERAS, image_size=size, render=render) as env:
        env.reset(0)
        env.render()  # warm-up (GL context, shaders)
        start = time.perf_counter()
        for _ in range(frames):
            env.render()
        return (time.perf_counter() - start) / (frames * len(CAMERAS)) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=112)
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()
    base = ms_per_frame(args.size, args.frames, BASELINE_RENDER)
    chosen = ms_per_frame(args.size, args.frames, RenderConfig())
    full = ms_per_frame(args.size, args.frames, replace(BASELINE_RENDER, shadows=True, reflections=True))
    print(f"kitchen {args.size}px, one view: {base:.0f} ms/frame render-v1 (no shadows, no reflections), "
          f"{chosen:.0f} ms/frame with {RenderConfig().version('kitchen')} ({base / chosen:.2f}x faster), "
          f"{full:.0f} ms/frame with shadows and reflections ({full / base:.1f}x slower)")

if __name__ == "__main__":
    main()
