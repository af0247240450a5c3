"""Does the visual-MPC pixel cost point towards the goal? One rank correlation per camera and seed.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/planning_cost.py [--cameras top_cap2 corner ...] [--seeds 4]

For each reset seed of MetaWorld `reach` (the planning seeds 1000, 1001, ...), the goal image is
rendered as `stp maskvit plan` renders it (the tool centre within 1 cm of the target); then random-action
episodes (actions uniform in the box, held 8 physics steps, as the random videos) visit states
whose pixel cost (mean squared error to the goal image in [-1, 1], the planner's per-frame cost)
and true tool-centre-to-goal distance are recorded every 4 physics steps (one control step). A camera whose
Spearman correlation is not clearly positive gives a cost that a perfect planner cannot use.
"""

from __future__ import annotations

import argparse

from stp.env import setup_environment  # noqa: E402

setup_environment()  # headless rendering, before mujoco loads

import numpy as np  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

from maskvit.plan import goal_image  # noqa: E402
from maskvit.sim import VideoConfig, frame_of, goal_distance, make_env, step_env  # noqa: E402


def cost_distance_correlation(camera: str, seed: int, episodes: int, steps: int, image_size: int) -> float:
    env = make_env(VideoConfig(task="reach", camera=camera, image_size=image_size))
    try:
        goal, _ = goal_image(env, seed, repeat=4)
        goal = goal.astype(np.float32) / 127.5 - 1
        rng = np.random.default_rng(seed)
        distances, costs = [], []
        for _ in range(episodes):
            env.reset(seed)
            for t in range(steps):
                if t % 2 == 0:
                    action = rng.uniform(env.action_low, env.action_high).astype(np.float32)
                obs, _ = step_env(env, action, 4)
                frame = frame_of(obs).astype(np.float32) / 127.5 - 1
                distances.append(goal_distance(env))
                costs.append(float(((frame - goal) ** 2).mean()))
        return float(spearmanr(distances, costs)[0])
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", nargs="+", default=["top_cap2", "corner", "corner2", "corner3", "topview", "behindGripper"])
    parser.add_argument("--seeds", type=int, default=4, help="reset seeds 1000, 1001, ... (the planning seeds)")
    parser.add_argument("--episodes", type=int, default=6, help="random-action episodes per seed")
    parser.add_argument("--steps", type=int, default=10, help="control steps (4 physics steps each) per episode")
    parser.add_argument("--image-size", type=int, default=64)
    args = parser.parse_args()
    print(f"MetaWorld reach, {args.image_size} px, {args.seeds} seeds x {args.episodes} random episodes x {args.steps} control steps")
    print("Spearman rank correlation of pixel cost to the goal image with the tool-centre-to-goal distance (want > 0):")
    for camera in args.cameras:
        values = [cost_distance_correlation(camera, 1000 + i, args.episodes, args.steps, args.image_size) for i in range(args.seeds)]
        print(f"  {camera:14s} " + " ".join(f"{v:+.2f}" for v in values) + f"   mean {np.mean(values):+.2f}", flush=True)


if __name__ == "__main__":
    main()
