"""The DMControl planning experts: their real-env returns, and the planner's cost per control step.

`returns`: real-env episodes of the experts (no rendering) through the one episode loop
(eval/episode.py): return, seconds per episode, action smoothness (mean |a_t - a_{t-1}|); one JSON line
per episode appended to OUT/results.jsonl as it finishes (a rerun skips them), OUT/summary.md.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/expert.py returns --tasks walker-walk --seeds 1 2 3 --out runs/experts

`cost`: planner cost per control step, `mujoco.rollout` (C threads) vs a Python loop of `physics.step`.
For each task, the expert's planner (configs/experts/dmcontrol.yaml) plans a few control steps
from the same env state three ways, in this one process:
  1. `mujoco.rollout.Rollout` with one thread per core (what the expert uses),
  2. `mujoco.rollout` on the calling thread (1 thread),
  3. the same candidate rollouts as a Python loop of dm_control `physics.set_control` +
     `physics.step` per physics step, rewards from the recorded states (the same vectorised reward).
The rewards of 1 and 3 are checked to agree, then the median ms per control step (the three
methods interleaved step by step) and the ratio loop / rollout are printed. On a shared machine
thread pools suffer most from other processes: only ratios from one run compare.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/expert.py cost
    .venv/bin/python benchmarks/expert.py cost --tasks walker-walk cheetah-run --steps 5
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

import mujoco
import numpy as np

from stp.env import setup_environment

setup_environment()  # headless rendering, before mujoco loads
from eval.episode import rollout_expert
from eval.suites.experts.planner import PlannerConfig, PlanningExpert, SamplingPlanner, load_experts_config
from eval.suites.dmcontrol import DMControlEnv
from stp.io import append_jsonl, read_jsonl

TASKS = ["reacher-hard", "walker-stand", "walker-walk", "cheetah-run", "finger-spin"]
log = logging.getLogger("benchmarks.expert")


def loop_simulate(planner: SamplingPlanner, physics, knots: np.ndarray, state: np.ndarray, warmstart: np.ndarray) -> np.ndarray:
    """planner.simulate's rewards (K, H), stepping a dm_control Physics of the planning model in Python."""
    model, data = physics.model.ptr, physics.data.ptr
    controls = np.einsum("hk,bku->bhu", planner.weights, knots)
    batch, horizon = controls.shape[:2]
    qpos = np.empty((batch, horizon, model.nq))
    qvel = np.empty((batch, horizon, model.nv))
    sensors = np.empty((batch, horizon, model.nsensordata))
    for b in range(batch):
        mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        data.qacc_warmstart[:] = warmstart
        mujoco.mj_forward(model, data)
        for k in range(horizon):
            for _ in range(planner.n_sub):
                physics.set_control(controls[b, k])
                physics.step()  # dm_control's step leaves position/velocity sensors up to date
            qpos[b, k], qvel[b, k], sensors[b, k] = data.qpos, data.qvel, data.sensordata
    return planner.reward(qpos, qvel, sensors) + planner.reward.planning_bonus(qpos, qvel, sensors)


def time_step(planner: SamplingPlanner, plan: np.ndarray, state: np.ndarray, warmstart: np.ndarray, simulate=None) -> float:
    """Seconds of one steady-state planning step (`iterations`, not the warm-up) from `plan` at `state`."""
    planner.plan, planner.steps = plan.copy(), 1
    if simulate is not None:
        original = planner.simulate
        planner.simulate = lambda knots, s, w: (simulate(knots, s, w), np.einsum("hk,bku->bhu", planner.weights, knots))
    start = time.perf_counter()
    planner.action(state, warmstart)
    seconds = time.perf_counter() - start
    if simulate is not None:
        planner.simulate = original
    return seconds


def run_episode(task: str, seed: int, steps: int = 1000, config: PlannerConfig | None = None, nthread: int | None = None) -> dict:
    """One real-env episode of the expert (no rendering): return, seconds, action smoothness."""
    with DMControlEnv(task, cameras=(), image_size=0) as env:
        expert = PlanningExpert(env, config=config, nthread=nthread)
        start = time.perf_counter()
        frames, info = rollout_expert(env, expert, seed, steps)
        seconds = time.perf_counter() - start
        expert.close()
    actions = frames["action"]
    smoothness = float(np.abs(np.diff(actions, axis=0)).mean()) if len(actions) > 1 else 0.0
    return {
        "task": task,
        "seed": int(seed),
        "steps": info["length"],
        "return": float(info["return"]),
        "seconds": float(seconds),
        "action_smoothness": smoothness,
        "mean_abs_action": float(np.abs(actions).mean()),
    }


def summarize(records: list[dict]) -> str:
    """A markdown table: per task mean / std / min of returns, s/episode, smoothness."""
    lines = ["| task | episodes | return mean | std | min | s/episode | mean abs(a_t - a_t-1) |", "|---|---|---|---|---|---|---|"]
    for task in dict.fromkeys(r["task"] for r in records):
        rows = [r for r in records if r["task"] == task]
        returns = np.array([r["return"] for r in rows])
        lines.append(
            f"| {task} | {len(rows)} | {returns.mean():.1f} | {returns.std():.1f} | {returns.min():.1f} | "
            f"{np.mean([r['seconds'] for r in rows]):.1f} | {np.mean([r['action_smoothness'] for r in rows]):.3f} |"
        )
    return "\n".join(lines)


def returns(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    args.out.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(message)s", handlers=[logging.FileHandler(args.out / "log.txt"), logging.StreamHandler()]
    )
    experts = load_experts_config(args.overrides)
    nthread = experts.nthread if args.nthread is None else args.nthread
    results = args.out / "results.jsonl"
    records = read_jsonl(results)
    done = {(r["task"], r["seed"]) for r in records}
    todo = [(task, seed) for task in args.tasks for seed in args.seeds if (task, seed) not in done]
    log.info("experts: %d episodes to run (%d already in %s), nthread=%d", len(todo), len(done), results, nthread)
    for task, seed in tqdm(todo, desc="expert episodes"):
        record = run_episode(task, seed, args.steps, experts.task(task), nthread)
        record["nthread"] = nthread
        records.append(record)
        append_jsonl(results, record)  # appended as they come: the run is resumable
        log.info("%s seed %d: return %.1f in %.1f s, smoothness %.3f", task, seed, record["return"], record["seconds"], record["action_smoothness"])
    table = summarize([r for r in records if r["task"] in args.tasks and r["seed"] in args.seeds])
    (args.out / "summary.md").write_text(table + "\n")
    print(table)
    return 0


def cost(args: argparse.Namespace) -> int:
    cores = os.cpu_count() or 1
    experts = load_experts_config()
    print(f"planner cost per control step (median of {args.steps}, interleaved); rollout threads = {cores} cores")
    print("| task | K x H x substeps x iters | rollout (cores) ms | us / physics step | rollout (1 thread) ms | Python loop ms | loop / rollout |")
    print("|---|---|---|---|---|---|---|")
    for task in args.tasks:
        config = experts.task(task)
        with DMControlEnv(task, cameras=(), image_size=0) as env:
            env.reset(0)
            expert = PlanningExpert(env, config=config, nthread=cores)
            expert.reset(0)
            for _ in range(args.warmup_steps):
                env.step(expert.act())
            planner = expert.planner
            # The same candidates both ways agree (the loop is the reference for the speed-up).
            knots = np.concatenate([planner.plan[None], np.clip(planner.plan + planner.rng.normal(0, config.noise_std, (3,) + planner.plan.shape), -1, 1)])
            state, warmstart = env.physics_state(), env.physics.data.ptr.qacc_warmstart.copy()
            physics = env.physics.copy(share_model=False)
            physics.model.ptr.opt.timestep = planner.model.opt.timestep
            reference, _ = planner.simulate(knots, state, warmstart)
            looped = loop_simulate(planner, physics, knots, state, warmstart)
            if not np.allclose(reference, looped, atol=1e-6):
                raise RuntimeError(f"{task}: rollout and Python-loop rewards differ by {np.abs(reference - looped).max():.3g}")
            plan = planner.plan.copy()
            single = SamplingPlanner(env.physics.model.ptr, planner.reward, config, env.n_sub_steps, nthread=1)
            looped_simulate = lambda k, s, w: loop_simulate(planner, physics, k, s, w)  # noqa: E731
            times = {"fast": [], "one": [], "slow": []}
            for _ in range(args.steps):  # interleaved, so a change in the machine's load hits all three
                times["fast"].append(time_step(planner, plan, state, warmstart))
                times["one"].append(time_step(single, plan, state, warmstart))
                times["slow"].append(time_step(planner, plan, state, warmstart, simulate=looped_simulate))
            fast, one, slow = (float(np.median(times[key])) for key in ("fast", "one", "slow"))
            single.close()
            expert.close()
        shape = f"{config.num_samples} x {config.horizon} x {planner.n_sub} x {config.iterations}"
        physics_steps = config.num_samples * (config.horizon * planner.n_sub + 1) * config.iterations
        print(
            f"| {task} | {shape} | {fast * 1e3:.1f} | {fast * 1e6 / physics_steps:.2f} | {one * 1e3:.1f} | {slow * 1e3:.1f} | {slow / fast:.1f} |",
            flush=True,
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    modes = parser.add_subparsers(dest="mode", required=True)
    measure = modes.add_parser("returns", help="real-env returns, seconds per episode and smoothness of the experts")
    measure.add_argument("--tasks", nargs="+", default=TASKS)
    measure.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    measure.add_argument("--steps", type=int, default=1000)
    measure.add_argument("--nthread", type=int, default=None, help="rollout threads (default: the config's; 0 = cores)")
    measure.add_argument("--out", type=Path, required=True, help="folder for results.jsonl, log.txt, summary.md")
    measure.add_argument("overrides", nargs="*", help="config overrides, e.g. walker_walk.horizon=25")
    measure.set_defaults(func=returns)
    timing = modes.add_parser("cost", help="planner cost per control step: mujoco.rollout vs a Python loop")
    timing.add_argument("--tasks", nargs="+", default=TASKS)
    timing.add_argument("--steps", type=int, default=10, help="control steps timed per method (median reported)")
    timing.add_argument("--warmup-steps", type=int, default=20, help="expert steps before timing (a state mid-motion)")
    timing.set_defaults(func=cost)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
