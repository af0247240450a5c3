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

The goal image is the camera image of the same seeded scene with the tool centre at the goal
(within `goal_tolerance`, well inside the 5 cm success region). Policies run on the same seeds form
an attribution ladder: `oracle_cem` (the same CEM and cost on true simulator rollouts: what planner
and cost reach with a perfect model) -> `oracle_tokenizer_cem` (those rollouts' frames passed
through the tokenizer: what the tokenizer alone loses) -> `maskvit_cem` (MaskViT's predictions),
plus a random Gaussian policy (the paper's baseline).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from stp.progress import bar

from maskvit.sim import VideoConfig, approach_action, frame_of, goal_distance, make_env, step_env
from maskvit.tokenizer import to_model_range
from stp.io import append_jsonl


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
    shape: tuple[int, int],
    samples: int,
    iterations: int,
    elite_fraction: float,
    beta: float,
    init_std: float = 1.0,
    bounds: tuple[float, float] = (-1.0, 1.0),
    mean: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    """Minimise cost_fn((M, H, A) actions) -> (M,) costs over action sequences of `shape` (H, A) within `bounds`.

    Returns the best-scoring sequence of the last iteration (H, A), which the paper executes (A.2),
    the last elites' mean (H, A), and the best cost of each iteration.
    """
    low, high = bounds
    mu = torch.zeros(shape) if mean is None else mean.clone()
    sigma = torch.full(shape, float(init_std))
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


def to_frames(images) -> torch.Tensor:
    """uint8 (..., H, W, 3) numpy images -> float (..., 3, H, W) in [-1, 1]."""
    return to_model_range(torch.from_numpy(np.ascontiguousarray(images)))


class VisualCost:
    """Predict H frames for (M, H, A) action sequences from the last context frames; pixel L2 to the goal.

    With c = model.cfg.context_frames, the model sees the last c observed frames and the c - 1
    actions taken between them, then the H = frames - c planned actions (action t is taken at frame
    t). `sample_temperature` 0 decodes argmax ids (with `temperature` 0: deterministic predictions,
    so CEM ranks actions, not sampling noise); above 0 token ids are sampled, and the cost is the
    mean over `draws` predictions.
    """

    def __init__(self, model, tokenizer, decode_steps: int, last_step_weight: float, generator: torch.Generator | None = None,
                 schedule: str = "cosine", temperature: float = 0.0, sample_temperature: float = 0.0, draws: int = 1):
        self.model, self.tokenizer = model.eval(), tokenizer.eval()
        self.schedule, self.temperature, self.sample_temperature, self.draws = schedule, temperature, sample_temperature, draws
        self.decode_steps, self.last_step_weight, self.generator = decode_steps, last_step_weight, generator
        self.context_tokens: torch.Tensor | None = None
        self.context_actions: torch.Tensor | None = None
        self.goal: torch.Tensor | None = None

    def set_state(self, frames: list[np.ndarray], actions: list[np.ndarray], goal: np.ndarray) -> None:
        """The last c frames (oldest first), the c - 1 actions taken between them, and the goal image."""
        c = self.model.cfg.context_frames
        if len(frames) < c or len(actions) < c - 1:
            raise ValueError(f"MaskViT planning needs the last {c} frames and {c - 1} actions, got {len(frames)} and {len(actions)}")
        self.context_tokens = self.tokenizer.encode(to_frames(np.stack(frames[len(frames) - c :])))  # (c, h, w)
        self.context_actions = torch.from_numpy(np.stack(actions[len(actions) - (c - 1) :])).float() if c > 1 else None
        self.goal = to_frames(goal)

    @torch.no_grad()
    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        M, H, A = actions.shape
        T, c = self.model.cfg.frames, self.model.cfg.context_frames
        if H != T - c:
            raise ValueError(f"plan horizon {H} must equal the model's frames - context_frames = {T} - {c} = {T - c}")
        tokens = torch.full((M, T, *self.context_tokens.shape[-2:]), self.model.mask_id, dtype=torch.long)
        tokens[:, :c] = self.context_tokens
        acts = [actions, torch.zeros(M, 1, A)]  # no action after the last frame
        if self.context_actions is not None:
            acts.insert(0, self.context_actions.expand(M, -1, -1))
        acts = torch.cat(acts, dim=1)
        costs = torch.zeros(M)
        for _ in range(self.draws):
            pred, _ = self.model.predict(tokens, acts, steps=self.decode_steps, schedule=self.schedule, temperature=self.temperature,
                                        generator=self.generator, sample_temperature=self.sample_temperature)
            frames = self.tokenizer.decode(pred[:, c:].flatten(0, 1)).reshape(M, H, 3, *self.goal.shape[-2:])
            costs += pixel_cost(frames, self.goal, self.last_step_weight)
        return costs / self.draws


class SimulatorCost:
    """The same pixel cost with the true simulator in place of MaskViT (an oracle predictor).

    CEM with this cost shows what the planner, the cost and the budget can reach with perfect
    predictions, which separates planner errors from model errors. With a `tokenizer`, every
    rollout frame is encoded and decoded first: the oracle sees what a perfect MaskViT would
    predict through this tokenizer (the ladder's middle rung).
    """

    def __init__(self, env, action_repeat: int, last_step_weight: float, tokenizer=None):
        self.env, self.action_repeat, self.last_step_weight, self.tokenizer = env, action_repeat, last_step_weight, tokenizer
        self.start = None
        self.goal: torch.Tensor | None = None

    def set_state(self, frames: list[np.ndarray], actions: list[np.ndarray], goal: np.ndarray) -> None:
        self.start = self.env.snapshot()
        self.goal = to_frames(goal)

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
        frames = to_frames(np.stack(rollouts)).flatten(0, 1)
        if self.tokenizer is not None:
            frames = torch.cat([self.tokenizer.decode(self.tokenizer.encode(f)) for f in frames.split(256)])
        return pixel_cost(frames.reshape(*actions.shape[:2], *self.goal.shape), self.goal, self.last_step_weight)


def goal_image(env, seed: int, repeat: int, tolerance: float = 0.01, max_steps: int = 100) -> tuple[np.ndarray, float]:
    """The camera image of scene `seed` with the tool centre within `tolerance` of the target.

    MetaWorld reach: `approach_action` steers the tool centre, the point the success test measures
    (the scripted expert steers the hand body, whose goal state leaves the tool centre 4.9-5.0 cm
    from the target: on the success boundary). Returns (image, the goal state's distance).
    """
    obs = env.reset(seed)
    for _ in range(max_steps):
        if goal_distance(env) <= tolerance:
            break
        obs, _ = step_env(env, approach_action(env), repeat)
    distance = goal_distance(env)
    if distance > tolerance:
        raise RuntimeError(f"goal image of seed {seed}: the tool centre stays {distance:.3f} m from the target after {max_steps} steps")
    return frame_of(obs), distance


def run_episode(env, policy: str, seed: int, goal: np.ndarray, plan_cfg, video_cfg: VideoConfig,
                cost: VisualCost | SimulatorCost | None, rng: np.random.Generator, generator) -> dict:
    """One episode of `policy` ("random", or CEM with `cost`) from reset seed `seed`.

    The context history starts with the first frame repeated and zero actions (the paper executes
    one fixed initial action instead, A.2).
    """
    obs = env.reset(seed)
    A = env.action_dim
    frames, actions = [frame_of(obs)] * 2, [np.zeros(A, np.float32)]
    success_any = False
    plan: torch.Tensor | None = None
    t0 = time.perf_counter()
    for step in range(plan_cfg.episode_steps):
        k = step % plan_cfg.replan_every
        if policy == "random":
            action = np.clip(rng.normal(0.0, plan_cfg.init_std, size=A), -1, 1).astype(np.float32)
        else:
            if k == 0:
                cost.set_state(frames, actions, goal)
                start = None  # the initial distribution (mean 0, std init_std), as the paper
                if plan_cfg.warm_start and plan is not None:
                    start = torch.cat([plan[plan_cfg.replan_every :], torch.zeros(plan_cfg.replan_every, A)])[: plan_cfg.horizon]
                best, mean, _ = cem_optimize(cost, (plan_cfg.horizon, A), plan_cfg.samples, plan_cfg.iterations, plan_cfg.elite_fraction,
                                             plan_cfg.beta, plan_cfg.init_std, mean=start, generator=generator)
                plan = best if plan_cfg.execute == "best" else mean
            action = plan[k].numpy().astype(np.float32)
        obs, succ = step_env(env, action, video_cfg.action_repeat)
        frames, actions = [*frames[-7:], frame_of(obs)], [*actions[-7:], action]
        success_any = success_any or succ
    return {
        "policy": policy, "seed": seed, "success": bool(obs.success), "success_any": success_any,
        "final_distance": goal_distance(env), "wall_s": time.perf_counter() - t0,
    }


POLICIES = ("maskvit_cem", "oracle_tokenizer_cem", "oracle_cem", "random")


def summarize(records: list[dict]) -> dict[str, dict]:
    """Per policy: episodes, seeds, mean wall seconds, and success, reached (`success_any`) and mean final
    distance, each as (mean, low, high) with a 95% bootstrap interval over episodes (rliable, via eval.report.estimate)."""
    from eval.report import estimate

    out = {}
    for policy in [p for p in POLICIES if any(r["policy"] == p for r in records)]:
        rs = sorted((r for r in records if r["policy"] == policy), key=lambda r: r["seed"])
        row = {"episodes": len(rs), "seeds": [r["seed"] for r in rs], "wall_s": float(np.mean([r["wall_s"] for r in rs]))}
        for key in ("success", "success_any", "final_distance"):
            row[key] = estimate([np.array([float(r[key]) for r in rs])], lambda columns: float(columns[0].mean()))
        out[policy] = row
    return out


def evaluate_planning(model, tokenizer, video_cfg: VideoConfig, plan_cfg, results_path: str | Path) -> list[dict]:
    """Each of `plan_cfg.policies` on `plan_cfg.episodes` seeds; results appended to JSONL (resumable).

    maskvit_cem: CEM over MaskViT predictions; oracle_tokenizer_cem: over simulated rollouts seen
    through the tokenizer; oracle_cem: over simulated rollouts; random: Gaussian actions.
    """
    unknown = set(plan_cfg.policies) - set(POLICIES)
    if unknown:
        raise ValueError(f"plan.policies: unknown {sorted(unknown)}; expected a subset of {list(POLICIES)}")
    results_path = Path(results_path)
    settings = {"task": f"{video_cfg.suite}/{video_cfg.task}", "camera": video_cfg.camera, "steps": plan_cfg.episode_steps,
                "samples": plan_cfg.samples, "horizon": plan_cfg.horizon, "iterations": plan_cfg.iterations,
                "execute": plan_cfg.execute, "warm_start": plan_cfg.warm_start, "goal_tolerance": plan_cfg.goal_tolerance}
    model_settings = {"decode_steps": plan_cfg.decode_steps, "schedule": plan_cfg.schedule, "temperature": plan_cfg.temperature,
                      "prediction": plan_cfg.prediction, "cost_draws": plan_cfg.cost_draws}

    def settings_of(policy: str) -> dict:
        if policy == "random":
            return {k: settings[k] for k in ("task", "camera", "steps", "goal_tolerance")}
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
    if "oracle_tokenizer_cem" in plan_cfg.policies:
        costs["oracle_tokenizer_cem"] = SimulatorCost(env, video_cfg.action_repeat, plan_cfg.last_step_weight, tokenizer)
    if "maskvit_cem" in plan_cfg.policies:
        sample_temperature = 0.0 if plan_cfg.prediction == "argmax" else 1.0
        costs["maskvit_cem"] = VisualCost(model, tokenizer, plan_cfg.decode_steps, plan_cfg.last_step_weight, None, plan_cfg.schedule,
                                          plan_cfg.temperature, sample_temperature, plan_cfg.cost_draws)
    records = list(done)
    try:
        jobs = [(p, plan_cfg.seed + i) for i in range(plan_cfg.episodes) for p in plan_cfg.policies]
        for policy, seed in bar([j for j in jobs if j not in seen], desc="visual MPC"):
            goal, goal_dist = goal_image(env, seed, video_cfg.action_repeat, plan_cfg.goal_tolerance)
            generator = torch.Generator().manual_seed(seed)  # each episode reproducible on its own (resume, policy subsets)
            if policy == "maskvit_cem":
                costs[policy].generator = generator
            record = run_episode(env, policy, seed, goal, plan_cfg, video_cfg, costs[policy], np.random.default_rng(seed), generator)
            record.update({"goal_distance": goal_dist, **settings_of(policy)})
            append_jsonl(results_path, record)
            records.append(record)
    finally:
        env.close()
    return records
