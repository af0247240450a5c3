"""Franka-Kitchen rendering cost: ms per frame with shadows and reflections off (the default) vs on.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/kitchen_render.py [--size 112] [--frames 10]

Both suite views (left_cap, right_cap) of one env, the same state rendered again (physics
excluded); the ratio is against the shadows-off baseline run in the same process.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from eval.suites import RenderConfig  # noqa: E402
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
    base = ms_per_frame(args.size, args.frames, RenderConfig())
    full = ms_per_frame(args.size, args.frames, RenderConfig(shadows=True, reflections=True))
    print(f"kitchen {args.size}px, one view: {base:.0f} ms/frame without shadows and reflections, "
          f"{full:.0f} ms/frame with them ({full / base:.1f}x)")


if __name__ == "__main__":
    main()
