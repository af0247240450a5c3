"""MetaWorld rendering and demo collection speed; prints ratios against a baseline run in the same process.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/render.py [--frames 100] [--episodes 4]

1. Frames per second of one env's renderer (top_cap2 at the CPU profile's resolution), shadows
   and reflections off (the default) vs on; physics excluded (the same state rendered again).
2. Demo collection throughput (frames per second of `collect_demos`, rollout + rendering,
   LeRobot writing reported separately) with 1 vs 2 worker processes.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

from stp.env import setup_environment  # noqa: E402

setup_environment()  # headless rendering, before mujoco loads

from eval.collect import collect_demos  # noqa: E402
from eval.suites import RenderConfig, get_suite  # noqa: E402


def render_fps(task: str, image_size: int, render: RenderConfig, frames: int) -> float:
    suite = get_suite("metaworld")
    with suite.make_env(task, cameras=("top_cap2",), image_size=image_size, render=render) as env:
        env.reset(0)
        env.render()  # warm-up (GL context, shaders)
        start = time.perf_counter()
        for _ in range(frames):
            env.render()
        return frames / (time.perf_counter() - start)


def collection_fps(workers: int, episodes: int, horizon: int, image_size: int, folder: Path) -> tuple[float, float]:
    start = time.perf_counter()
    summary = collect_demos("metaworld", ["reach", "push"], folder / f"w{workers}", num_episodes=episodes,
                            image_size=image_size, horizon=horizon, keep_failed=True, workers=workers, progress=False)
    total = time.perf_counter() - start
    return summary["frames"] / summary["collect_seconds"], summary["frames"] / total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="assembly")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=4, help="episodes per task (2 tasks) for the collection test")
    parser.add_argument("--horizon", type=int, default=100)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    image_size = get_suite("metaworld").protocol("cpu").image_size

    off = render_fps(args.task, image_size, RenderConfig(), args.frames)
    shadows = render_fps(args.task, image_size, RenderConfig(shadows=True), args.frames)
    both = render_fps(args.task, image_size, RenderConfig(shadows=True, reflections=True), args.frames)
    print(f"render {args.task} top_cap2 {image_size}px, {args.frames} frames, cpus={os.cpu_count()}")
    print(f"  shadows+reflections off (baseline): {off:7.1f} fps ({1000 / off:.1f} ms/frame)")
    print(f"  shadows on                        : {shadows:7.1f} fps ({1000 / shadows:.1f} ms/frame)  off/on = {off / shadows:.2f}x")
    print(f"  shadows+reflections on            : {both:7.1f} fps ({1000 / both:.1f} ms/frame)  off/on = {off / both:.2f}x")

    with tempfile.TemporaryDirectory() as tmp:
        one_collect, one_total = collection_fps(1, args.episodes, args.horizon, image_size, Path(tmp))
        two_collect, two_total = collection_fps(2, args.episodes, args.horizon, image_size, Path(tmp))
    frames = 2 * args.episodes * args.horizon
    print(f"collect_demos reach+push, {frames} frames at {image_size}px (rollout+render; total incl. LeRobot writing)")
    print(f"  1 worker  (baseline): {one_collect:6.1f} fps rollout, {one_total:6.1f} fps total")
    print(f"  2 workers           : {two_collect:6.1f} fps rollout, {two_total:6.1f} fps total  "
          f"ratio {two_collect / one_collect:.2f}x rollout, {two_total / one_total:.2f}x total")


if __name__ == "__main__":
    main()
