"""CEM visual MPC over MaskViT-predicted frames (MaskViT paper, A.2 and Table 6).

Each planning round samples M action sequences of horizon H around a per-step mean with per-step
std; the noise is correlated over time, n_i = (1 - beta) u_i + beta n_{i-1}, u_i ~ N(0, sigma_i^2);
MaskViT predicts the H future frames from the current frame and the actions (iterative decoding,
few steps); the cost is the pixel L2 to the goal image summed over the predicted frames with the
last one weighted `last_step_weight`; the elites' mean/std become the next distribution. After
the last iteration the first `replan_every` actions of its best-scoring sequence are executed;
then it replans from the initial distribution (the paper's rule; `execute: mean` and
`warm_start: true` are the common alternative of executing the elites' mean and starting the
next round from the shifted plan).

The goal image is the camera image of the same seeded scene with the arm at the goal, obtained by
running the suite's scripted expert until success. A random Gaussian policy (the paper's baseline)
runs on the same seeds.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from maskvit.sim import VideoConfig, frame_of, make_env, step_env
from maskvit.tokenizer import to_model_range


def correlated_noise(std: torch.Tensor, samples: int, beta: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """(M, H, A) noise with n_i = (1 - beta) u_i + beta n_{i-1}, u_i ~ N(0, std_i^2) (Nagabandi et al. 2019)."""
    H, A = std.shape
    u = torch.randn(samples, H, A, generator=generator) * std
    n = torch.empty_like(u)
    n[:, 0] = u[:, 0]
    for i in range(1, H):
        n[:, i] = (1 - beta) * u[:, i] + beta * n[:, i - 1]
    return n


def cem_optimize(
    cost_fn: Callable[[torch.Tensor], torch.Tensor],
    horizon: int,
    action_dim: int,
    samples: int,
    iterations: int,
    elite_fraction: float,
    beta: float,
    init_std: float = 1.0,
    low: float = -1.0,
    high: float = 1.0,
    mean: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    """Minimise cost_fn((M, H, A) actions) -> (M,) costs.

    Returns the best-scoring sequence of the last iteration (H, A), which the paper executes (A.2),
    the last elites' mean (H, A), and the best cost of each iteration.
    """
    mu = torch.zeros(horizon, action_dim) if mean is None else mean.clone()
    sigma = torch.full((horizon, action_dim), float(init_std))
    n_elite = max(1, int(round(elite_fraction * samples)))
    best = []
    for _ in range(iterations):
        actions = (mu + correlated_noise(sigma, samples, beta, generator)).clamp(low, high)
        costs = cost_fn(actions)
        order = costs.argsort()
        elite = actions[order[:n_elite]]
        mu, sigma = elite.mean(0), elite.std(0, unbiased=False) + 1e-3
        best.append(float(costs[order[0]]))
    return actions[order[0]], mu, best


def pixel_cost(frames: torch.Tensor, goal: torch.Tensor, last_step_weight: float) -> torch.Tensor:
    """(M, H) costs: mean squared pixel error to the goal per frame (both in [-1, 1]), the last weighted more; summed."""
    per_step = ((frames.clamp(-1, 1) - goal) ** 2).mean(dim=(2, 3, 4))
    weights = torch.ones(per_step.shape[1])
    weights[-1] = last_step_weight
    return (per_step * weights).sum(-1)


class VisualCost:
    """Predict H frames for (M, H, A) action sequences from the current frame; pixel L2 to the goal."""

    def __init__(self, model, tokenizer, decode_steps: int, last_step_weight: float, generator: torch.Generator | None = None,
                 schedule: str = "cosine", temperature: float = 4.5):
        self.model, self.tokenizer = model.eval(), tokenizer.eval()
        self.schedule, self.temperature = schedule, temperature
        self.decode_steps, self.last_step_weight, self.generator = decode_steps, last_step_weight, generator
        self.context_tokens: torch.Tensor | None = None
        self.goal: torch.Tensor | None = None

    def set_state(self, frame: np.ndarray, goal: np.ndarray) -> None:
        x = to_model_range(torch.from_numpy(np.ascontiguousarray(frame))[None])
        self.context_tokens = self.tokenizer.encode(x)  # (1, h, w)
        self.goal = to_model_range(torch.from_numpy(np.ascontiguousarray(goal)))

    @torch.no_grad()
    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        M, H, A = actions.shape
        T = self.model.cfg.frames
        if H != T - 1:
            raise ValueError(f"plan horizon {H} must equal the model's frames - 1 = {T - 1} (one context frame)")
        tokens = torch.full((M, T, *self.context_tokens.shape[-2:]), self.model.mask_id, dtype=torch.long)
        tokens[:, 0] = self.context_tokens
        acts = torch.cat([actions, torch.zeros(M, 1, A)], dim=1)  # action t is taken at frame t; none after the last
        pred, _ = self.model.predict(tokens, acts, steps=self.decode_steps, schedule=self.schedule,
                                    temperature=self.temperature, generator=self.generator)
        frames = self.tokenizer.decode(pred[:, 1:].flatten(0, 1)).reshape(M, H, 3, *self.goal.shape[-2:])
        return pixel_cost(frames, self.goal, self.last_step_weight)


class SimulatorCost:
    """The same pixel cost with the true simulator in place of MaskViT (an oracle predictor).

    CEM with this cost shows what the planner, the cost and the budget can reach with perfect
    predictions, which separates planner errors from model errors.
    """

    def __init__(self, env, action_repeat: int, last_step_weight: float):
        self.env, self.action_repeat, self.last_step_weight = env, action_repeat, last_step_weight
        self.start = None
        self.goal: torch.Tensor | None = None

    def set_state(self, frame: np.ndarray, goal: np.ndarray) -> None:
        self.start = self.env.snapshot()
        self.goal = to_model_range(torch.from_numpy(np.ascontiguousarray(goal)))

    @torch.no_grad()
    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        rollouts = []
        try:
            for sequence in actions.numpy():
                self.env.restore(self.start)
                frames = [frame_of(step_env(self.env, a.astype(np.float32), self.action_repeat)[0]) for a in sequence]
                rollouts.append(np.stack(frames))
        finally:
            self.env.restore(self.start)
        frames = to_model_range(torch.from_numpy(np.stack(rollouts)).flatten(0, 1)).reshape(*actions.shape[:2], *self.goal.shape)
        return pixel_cost(frames, self.goal, self.last_step_weight)


def goal_image(env, suite_name: str, seed: int, repeat: int, max_steps: int = 300) -> tuple[np.ndarray, bool]:
    """The camera image of scene `seed` with the arm at the goal (scripted expert until success)."""
    from eval.suites import get_suite

    expert = get_suite(suite_name).make_expert(env)
    obs = env.reset(seed)
    expert.reset(seed)
    for _ in range(max_steps):
        obs, _, _, _ = env.step(expert.act(obs))
        if obs.success:
            break
    frame = frame_of(obs)
    return frame, bool(obs.success)


def hand_goal_distance(env) -> float:
    """MetaWorld reach: the distance its success test uses (gripper tool centre to target, success <= 5 cm).

    Not the observation's hand position, which is the end-effector body about 4.5 cm above the tool centre.
    """
    return float(np.linalg.norm(env.env.tcp_center - env.env._target_pos))


def run_episode(env, policy: str, seed: int, goal: np.ndarray, plan_cfg, video_cfg: VideoConfig,
                cost: VisualCost | SimulatorCost | None, rng: np.random.Generator, generator) -> dict:
    """One episode of `policy` ("random", or CEM with `cost`) from reset seed `seed`."""
    obs = env.reset(seed)
    success_any = False
    plan: torch.Tensor | None = None
    t0 = time.perf_counter()
    A = env.action_dim
    for step in range(plan_cfg.episode_steps):
        k = step % plan_cfg.replan_every
        if policy == "random":
            action = np.clip(rng.normal(0.0, plan_cfg.init_std, size=A), -1, 1).astype(np.float32)
        else:
            if k == 0:
                cost.set_state(frame_of(obs), goal)
                start = None  # the initial distribution (mean 0, std init_std), as the paper
                if plan_cfg.warm_start and plan is not None:
                    start = torch.cat([plan[plan_cfg.replan_every :], torch.zeros(plan_cfg.replan_every, A)])[: plan_cfg.horizon]
                best, mean, _ = cem_optimize(cost, plan_cfg.horizon, A, plan_cfg.samples, plan_cfg.iterations, plan_cfg.elite_fraction,
                                             plan_cfg.beta, plan_cfg.init_std, mean=start, generator=generator)
                plan = best if plan_cfg.execute == "best" else mean
            action = plan[k].numpy().astype(np.float32)
        obs, succ = step_env(env, action, video_cfg.action_repeat)
        success_any = success_any or succ
    return {
        "policy": policy, "seed": seed, "success": bool(obs.success), "success_any": success_any,
        "final_distance": hand_goal_distance(env), "wall_s": time.perf_counter() - t0,
    }


POLICIES = ("maskvit_cem", "oracle_cem", "random")


def evaluate_planning(model, tokenizer, video_cfg: VideoConfig, plan_cfg, results_path: str | Path,
                      schedule: str = "cosine", temperature: float = 4.5) -> list[dict]:
    """Each of `plan_cfg.policies` on `plan_cfg.episodes` seeds; results appended to JSONL (resumable).

    maskvit_cem: CEM over MaskViT predictions; oracle_cem: the same CEM and cost over simulated
    rollouts; random: Gaussian actions.
    """
    unknown = set(plan_cfg.policies) - set(POLICIES)
    if unknown:
        raise ValueError(f"plan.policies: unknown {sorted(unknown)}; expected a subset of {list(POLICIES)}")
    results_path = Path(results_path)
    settings = {"task": f"{video_cfg.suite}/{video_cfg.task}", "camera": video_cfg.camera, "steps": plan_cfg.episode_steps,
                "samples": plan_cfg.samples, "horizon": plan_cfg.horizon, "iterations": plan_cfg.iterations,
                "execute": plan_cfg.execute, "warm_start": plan_cfg.warm_start}
    model_settings = {"decode_steps": plan_cfg.decode_steps, "schedule": schedule, "temperature": temperature}

    def settings_of(policy: str) -> dict:
        return {**settings, **model_settings} if policy == "maskvit_cem" else settings

    done = []
    if results_path.is_file():
        done = [json.loads(line) for line in results_path.read_text().splitlines() if line.strip()]
    for r in done:
        differ = {k: (r.get(k), v) for k, v in settings_of(r["policy"]).items() if r.get(k) != v}
        if differ:
            raise ValueError(f"{results_path} holds results of other settings ({', '.join(f'{k}: {a!r} there, {b!r} now' for k, (a, b) in differ.items())});"
                             " use another run_dir or delete the file")
    seen = {(r["policy"], r["seed"]) for r in done}
    env = make_env(video_cfg)
    costs = {"random": None, "oracle_cem": SimulatorCost(env, video_cfg.action_repeat, plan_cfg.last_step_weight)}
    if "maskvit_cem" in plan_cfg.policies:
        costs["maskvit_cem"] = VisualCost(model, tokenizer, plan_cfg.decode_steps, plan_cfg.last_step_weight, None, schedule, temperature)
    records = list(done)
    try:
        jobs = [(p, plan_cfg.seed + i) for i in range(plan_cfg.episodes) for p in plan_cfg.policies]
        for policy, seed in tqdm([j for j in jobs if j not in seen], desc="visual MPC"):
            goal, reached = goal_image(env, video_cfg.suite, seed, video_cfg.action_repeat)
            generator = torch.Generator().manual_seed(seed)  # each episode reproducible on its own (resume, policy subsets)
            if policy == "maskvit_cem":
                costs[policy].generator = generator
            record = run_episode(env, policy, seed, goal, plan_cfg, video_cfg, costs[policy], np.random.default_rng(seed), generator)
            record.update({"goal_reached_by_expert": reached, **settings_of(policy)})
            results_path.parent.mkdir(parents=True, exist_ok=True)
            with results_path.open("a") as f:
                f.write(json.dumps(record) + "\n")
            records.append(record)
    finally:
        env.close()
    return records
