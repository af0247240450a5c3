"""Environment steps per second: reference-style loop, the machine's limit, and the toolkit's loop.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/rollout.py [--suites metaworld dmcontrol kitchen]

Per suite, in one run, with the suite's `cpu` protocol (task below, its cameras at its image size,
history, proprio and policy; a random-init ViT-tiny/16 at 112 px; torch 1 thread):
reference: one env in this process, shadows and reflections on (the reference's render setting,
           MSAA and the rest the model's own), one encoder call per camera per step (batch of 1),
           history fusion and policy per step: the CortexBench / R3M evaluation loop (timed after
           an untimed reset, encoder call, policy call and step, as the toolkit's loop is warmed).
reference, toolkit render: the same loop, fp32 too, with the toolkit's render settings
           (RenderConfig()). reference-toolkit-render / reference is the render factor, toolkit /
           reference-toolkit-render the loop factor (worker pool, batching, workers encoding); their
           product is toolkit / reference. The embedding change the render setting causes: cosine of
           the encoder's [CLS] between the two settings' frames of the same states (each seed's reset
           and 4 states 5 random-action steps apart), against what 5 control steps change.
limit:     one process per CPU, each stepping one env with uniform random actions and rendering its
           cameras with the toolkit's render settings (RenderConfig()), no encoder, no policy: what
           the cores can simulate and render (env start-up excluded).
toolkit:   eval.rollout.EnvPool with one worker per CPU, the protocol's episodes all at once, each
           worker rendering and encoding its own envs (worker start-up reported apart: it is paid
           once per task).
work limit: what the cores can do when every step must also be encoded: a step's core time in
           the limit loop plus its frames' encoder time (1 thread, at the toolkit's batch of
           ceil(episodes / workers) envs x cameras, measured here), spread over the cores.
main encodes: the same pool with the encoder in the main process (two alternating groups), as the
           loop was before the workers encoded.
With --rounds N every loop is measured N times in turn and each line gives its fastest round (the
least disturbed by other load on the machine). Ratios: toolkit / reference (target >= 10x) split into the render factor and the loop factor,
toolkit / limit, toolkit / work limit (target >= 85%; the work the limit leaves out: the encoder is
not free) and toolkit / main encodes. An env
lives in one worker, so with E episodes on W workers the busiest holds ceil(E / W) envs and the
toolkit can reach at most E / (W ceil(E / W)) of the work limit (5 episodes on 2 workers: 83%).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from dataclasses import replace

import numpy as np
import torch

from stp.env import setup_environment

setup_environment()  # headless rendering, before mujoco loads
from eval.features import History, policy_inputs
from eval.policy import make_policy
from eval.rollout import EnvPool, EnvSpec, PolicyAgent, episode_seeds
from eval.suites.base import BASELINE_RENDER, RenderConfig, get_suite

TASKS = {"metaworld": "drawer-open", "dmcontrol": "reacher-hard", "kitchen": "microwave"}


def reference_loop(encoder, policy, spec: EnvSpec, seeds, steps: int, k: int, use_proprio: bool) -> tuple[int, float]:
    """One env, one encoder call per camera and step: (env steps, seconds) for `steps` steps over `seeds`."""
    env = get_suite(spec.suite).make_env(spec.task, cameras=spec.cameras, image_size=spec.image_size, render=spec.render)

    def embed(obs):
        return [encoder(encoder.preprocess(obs.images[c])) for c in spec.cameras]

    try:
        with torch.inference_mode():
            obs = env.reset(seeds[0])  # untimed warm-up: the first render and encoder call pay one-time costs
            policy(policy_inputs(History(k).reset(embed(obs)), torch.from_numpy(obs.proprio)[None] if use_proprio else None))
            env.step(np.zeros(env.action_dim))
            done_steps, start = 0, time.perf_counter()
            for seed in seeds:
                np.random.seed(seed)
                obs = env.reset(seed)
                history = History(k)
                windows = history.reset(embed(obs))
                while done_steps < steps:
                    proprio = torch.from_numpy(obs.proprio)[None] if use_proprio else None
                    action = policy(policy_inputs(windows, proprio)).double().numpy()[0]
                    obs, _, done, _ = env.step(action)
                    done_steps += 1
                    if done:
                        break
                    windows = history.push(embed(obs))
                if done_steps >= steps:
                    break
    finally:
        env.close()
    return done_steps, time.perf_counter() - start


def embedding_change(encoder, a: EnvSpec, b: EnvSpec, seeds, states: int = 5, gap: int = 5) -> tuple[float, float]:
    """(1 - mean cos between the [CLS] of `a`'s and `b`'s frames of the same states, 1 - mean cos between
    `a`'s frames `gap` control steps apart): what the render setting changes, and the scale of 5 steps."""
    suite = get_suite(a.suite)
    env_a = suite.make_env(a.task, cameras=a.cameras, image_size=a.image_size, render=a.render)
    env_b = suite.make_env(b.task, cameras=b.cameras, image_size=b.image_size, render=b.render)
    frames_a, frames_b = [], []
    try:
        for seed in seeds[:2]:
            rng = np.random.default_rng(seed)
            for env in (env_a, env_b):
                np.random.seed(seed)
                env.reset(seed)
            for state in range(states):
                if state:
                    for _ in range(gap):
                        action = rng.uniform(env_a.action_low, env_a.action_high)
                        env_a.step(action)
                        env_b.step(action)
                frames_a.append(np.stack([env_a.render()[c] for c in a.cameras]))
                frames_b.append(np.stack([env_b.render()[c] for c in b.cameras]))
    finally:
        env_a.close()
        env_b.close()
    with torch.inference_mode():
        ea = encoder(encoder.preprocess(np.concatenate(frames_a))).float().reshape(len(frames_a), len(a.cameras), -1)
        eb = encoder(encoder.preprocess(np.concatenate(frames_b))).float().reshape(len(frames_b), len(b.cameras), -1)
    cos = torch.nn.functional.cosine_similarity
    change = 1 - cos(ea, eb, dim=-1).mean().item()
    per_seed = ea.reshape(-1, states, len(a.cameras), ea.shape[-1])
    steps = 1 - cos(per_seed[:, 1:], per_seed[:, :-1], dim=-1).mean().item()
    return change, steps


def _limit_worker(spec: EnvSpec, steps: int, seed: int, ready, go, out) -> None:
    env = get_suite(spec.suite).make_env(spec.task, cameras=spec.cameras, image_size=spec.image_size, render=spec.render)
    rng = np.random.default_rng(seed)
    env.reset(seed)
    ready.put(True)
    go.wait()
    done_steps = 0
    while done_steps < steps:
        _, _, done, _ = env.step(rng.uniform(env.action_low, env.action_high))
        done_steps += 1
        if done:
            env.reset(seed)
    env.close()
    out.put(done_steps)


def limit_loop(spec: EnvSpec, steps_per_process: int, processes: int) -> tuple[int, float]:
    """`processes` env-only loops at once: (env steps of all, seconds from the start signal to the last one done)."""
    context = mp.get_context("spawn")
    ready, out, go = context.Queue(), context.Queue(), context.Event()
    workers = [context.Process(target=_limit_worker, args=(spec, steps_per_process, 100 + i, ready, go, out), daemon=True)
               for i in range(processes)]
    for w in workers:
        w.start()
    for _ in workers:
        ready.get()
    start = time.perf_counter()
    go.set()
    total = sum(out.get() for _ in workers)
    seconds = time.perf_counter() - start
    for w in workers:
        w.join()
    return total, seconds


def encoder_seconds(encoder, frames: int, image_size: int, repeats: int = 20) -> float:
    """Seconds per frame of one encoder call on `frames` frames, 1 thread (the best of `repeats` calls)."""
    images = np.random.default_rng(0).integers(0, 256, (frames, image_size, image_size, 3), dtype=np.uint8)
    best = float("inf")
    with torch.inference_mode():
        encoder(encoder.preprocess(images))
        for _ in range(repeats):
            start = time.perf_counter()
            encoder(encoder.preprocess(images))
            best = min(best, time.perf_counter() - start)
    return best / frames


def pool_loop(encoder, policy, spec: EnvSpec, seeds, horizon: int, k: int, use_proprio: bool, workers: int,
              encode_in_workers: bool = True):
    """The toolkit's loop: (env steps, seconds of the evaluation, seconds to start the workers)."""
    start = time.perf_counter()
    with EnvPool(spec, workers, encode_in_workers=encode_in_workers) as pool:
        pool.evaluate(PolicyAgent(encoder, policy, spec.cameras, k, use_proprio), seeds, 1)  # builds every env
        startup = time.perf_counter() - start
        agent = PolicyAgent(encoder, policy, spec.cameras, k, use_proprio)
        start = time.perf_counter()
        results = pool.evaluate(agent, seeds, horizon)
        seconds = time.perf_counter() - start
    return sum(r.length for r in results), seconds, startup


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suites", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--horizon", type=int, default=50, help="steps per episode of the toolkit's loop")
    parser.add_argument("--reference-steps", type=int, default=50, help="env steps of the reference loop")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="env processes (limit and toolkit)")
    parser.add_argument("--limit-steps", type=int, default=400, help="env steps per process of the limit loop (at least)")
    parser.add_argument("--rounds", type=int, default=1, help="measure every loop this many times in turn; the fastest counts")
    parser.add_argument("--episodes", type=int, default=None, help="episodes at once in the toolkit loop (default: the protocol's)")
    parser.add_argument("--amp", default="auto", help="the toolkit loop's encoder precision (stp bc's default: auto); the reference runs fp32")
    args = parser.parse_args()
    from stp.formats.random_init import random_encoder
    from stp.precision import resolve_precision

    toolkit_precision = resolve_precision(args.amp, "cpu")

    torch.set_num_threads(1)
    encoder = random_encoder("vit_tiny_patch16", 112)
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start; torch {torch.__version__}, "
          f"1 thread; encoder {encoder.name} at {encoder.image_size} px (D={encoder.embed_dim}); reference fp32, toolkit {toolkit_precision}")
    summary = []
    for suite in args.suites:
        protocol = get_suite(suite).protocol("cpu")
        task, cameras, k = TASKS[suite], tuple(protocol.cameras), protocol.history_window
        reference = EnvSpec(suite, task, cameras, protocol.image_size, replace(BASELINE_RENDER, shadows=True, reflections=True))
        ours = EnvSpec(suite, task, cameras, protocol.image_size, RenderConfig())
        seeds = episode_seeds(100, args.episodes or protocol.episodes)
        with get_suite(suite).make_env(task, cameras=(), image_size=protocol.image_size) as env:
            action_dim = env.action_dim
            proprio_dim = len(env.reset(100).proprio) if protocol.use_proprio else 0
        torch.manual_seed(0)
        policy = make_policy(protocol.bc_policy, k * encoder.embed_dim * len(cameras) + proprio_dim, action_dim).eval()
        print(f"\n{suite} {task}: {len(cameras)} camera(s) {','.join(cameras)} at {protocol.image_size} px, history {k}, "
              f"proprio {proprio_dim}, {protocol.bc_policy}; toolkit render {ours.render_version}")
        change, step_change = embedding_change(encoder, reference, ours, seeds)
        busiest = -(-len(seeds) // args.workers)  # envs of the busiest worker
        batch, balance = busiest * len(cameras), len(seeds) / (args.workers * busiest)
        total = len(seeds) * args.horizon
        best: dict[str, float] = {}  # the fastest of the rounds per loop: the least disturbed by the machine's load
        startup = 0.0
        for round_ in range(args.rounds):
            encoder.set_precision("fp32")
            rates = {"reference": reference_loop(encoder, policy, reference, seeds, args.reference_steps, k, protocol.use_proprio),
                     "reference_ours": reference_loop(encoder, policy, ours, seeds, args.reference_steps, k, protocol.use_proprio),
                     "limit": limit_loop(ours, max(args.limit_steps, -(-total // args.workers)), args.workers)}
            encoder.set_precision(toolkit_precision)
            frame_seconds = encoder_seconds(encoder, batch, protocol.image_size)
            rates["work_limit"] = (1.0, 1 / (args.workers / (args.workers / (rates["limit"][0] / rates["limit"][1])
                                                             + len(cameras) * frame_seconds)))
            rates["main"] = pool_loop(encoder, policy, ours, seeds, args.horizon, k, protocol.use_proprio, args.workers, False)[:2]
            *toolkit, startup = pool_loop(encoder, policy, ours, seeds, args.horizon, k, protocol.use_proprio, args.workers)
            rates["toolkit"] = tuple(toolkit)
            rates = {name: steps / seconds for name, (steps, seconds) in rates.items()}
            best = {name: max(rate, best.get(name, 0.0)) for name, rate in rates.items()}
            best["frame_ms"] = min(1e3 * frame_seconds, best.get("frame_ms", float("inf")))
            print(f"  round {round_ + 1}/{args.rounds}: " + ", ".join(f"{name} {rate:.1f}" for name, rate in rates.items())
                  + f" steps/s; encoder {1e3 * frame_seconds:.2f} ms/frame; load average {os.getloadavg()[0]:.1f}", flush=True)
        ref_rate, ref2_rate, lim_rate = best["reference"], best["reference_ours"], best["limit"]
        work_rate, main_rate, rate = best["work_limit"], best["main"], best["toolkit"]
        rounds = f"best of {args.rounds} round(s)"
        print(f"  reference (1 env, shadows on, 1 encoder call/step) : {ref_rate:7.1f} steps/s  ({args.reference_steps} steps, {rounds})")
        print(f"  reference, toolkit render (1 env, {ours.render_version.split()[0]}, 1 encoder call/step): {ref2_rate:7.1f} steps/s  "
              f"render factor {ref2_rate / ref_rate:.2f}x; embedding change 1 - cos {change:.2e} (5 control steps: "
              f"{step_change:.2e}, share {100 * change / step_change:.0f}%)")
        print(f"  limit     ({args.workers} env processes, no encoder)          : {lim_rate:7.1f} steps/s")
        print(f"  work limit (limit + {len(cameras)} x {best['frame_ms']:.2f} ms encoder/frame at batch {batch}): {work_rate:7.1f} steps/s")
        print(f"  main encodes (the loop before 2026-12-15: 2 groups, batched encoder in the main process): {main_rate:7.1f} steps/s")
        print(f"  toolkit   ({args.workers} workers, {len(seeds)} episodes at once)       : {rate:7.1f} steps/s  "
              f"({total} steps; start-up {startup:.1f} s)  {rate / ref_rate:.1f}x the reference "
              f"(render factor {ref2_rate / ref_rate:.2f}x x loop factor {rate / ref2_rate:.2f}x), "
              f"{100 * rate / lim_rate:.0f}% of the limit, {100 * rate / work_rate:.0f}% of the work limit "
              f"(at most {100 * balance:.0f}% with {busiest} of {len(seeds)} envs in the busiest worker), "
              f"{rate / main_rate:.2f}x main-process encoding")
        summary.append(f"{suite} {task}: reference {ref_rate:.1f}; reference, toolkit render {ref2_rate:.1f} (render factor "
                       f"{ref2_rate / ref_rate:.2f}x, 1 - cos {change:.1e} = {100 * change / step_change:.0f}% of 5 steps'); "
                       f"limit {lim_rate:.1f}; work limit {work_rate:.1f} ({len(cameras)} x {best['frame_ms']:.2f} ms/frame at batch {batch}); "
                       f"main encodes {main_rate:.1f}; toolkit {rate:.1f} steps/s: loop factor {rate / ref2_rate:.2f}x, "
                       f"{rate / ref_rate:.1f}x the reference, {100 * rate / work_rate:.0f}% of the work limit (at most {100 * balance:.0f}%)")
    print("\nsummary (steps/s):", *summary, sep="\n")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
