"""A deterministic DMControl expert: the sampling-MPC planner distilled into a state MLP (DAgger).

The planner's action at a state is noisy (re-planning from one state spreads it by 13-38% of the
action variance) and depends on its hidden warm-started plan, so demos recorded from it carry
label noise that no policy can fit. Distillation removes it:

1. Round 0: `label_seeds` planners (other random seeds) drive `first_episodes` episodes in lockstep:
   the applied action is their mean, and every planner keeps its own warm-started plan.
2. Rounds 1..R (DAgger, Ross et al. 2011): the current MLP drives each step with probability
   1 - beta^i; the planners still plan at every visited state (their plans shifted as if their own
   action had been applied) and the label is the mean of their actions. States and labels of all
   rounds are aggregated.
3. After each round a fresh MLP (state -> tanh action, hidden 256 x 2) is trained on everything.

The MLP is a function of the dm_control observation (`Observation.state`) alone, so demos
recorded from it are labelled by the same deterministic function everywhere. Its weights and a
JSON summary (returns per round, label spread) are written to `out` (safetensors + JSON);
`MLPExpert` (eval/suites/experts/mlp.py) loads them (DMControlSuite.make_expert does when
`eval/suites/experts/distilled/{task}` exists).

    python -m eval.experts.distill --task walker-walk --horizon 250 --out eval/suites/experts/distilled/walker-walk
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from eval.suites.experts.mlp import StateMLP, distilled_folder, save_mlp

log = logging.getLogger("stp.distill")

BASE_SEED = 200_000  # distillation scenes: apart from demos (100_000 / 5000) and evaluation seeds (100-324)


@dataclass
class DistillConfig:
    task: str
    horizon: int = 250
    first_episodes: int = 24  # round 0: episodes driven by the planners (the bulk of the state coverage)
    rounds: int = 3  # DAgger rounds after round 0
    episodes: int = 8  # episodes per DAgger round
    beta: float = 0.5  # DAgger mixing: in round i a step is driven by the planners with probability beta ** i
    label_seeds: int = 3  # planners whose actions are averaged into a label
    eval_episodes: int = 10  # MLP (and planner-mean) returns measured on seeds BASE_SEED + 10_000 + i
    hidden: int = 256
    epochs: int = 300
    lr: float = 1e-3
    batch_size: int = 256
    seed: int = 0


def train_mlp(states: np.ndarray, actions: np.ndarray, config: DistillConfig) -> StateMLP:
    """A fresh StateMLP fitted by MSE (Adam, shuffled minibatches), seeded by `config.seed`."""
    torch.manual_seed(config.seed)
    x = torch.from_numpy(states.astype(np.float32))
    y = torch.from_numpy(np.clip(actions, -0.999, 0.999).astype(np.float32))
    model = StateMLP(x.shape[1], y.shape[1], config.hidden)
    model.mean.copy_(x.mean(0))
    model.std.copy_(x.std(0).clamp_min(1e-3))
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    generator = torch.Generator().manual_seed(config.seed)
    steps = max(1, len(x) // config.batch_size)
    for _ in range(config.epochs):
        order = torch.randperm(len(x), generator=generator)
        for step in range(steps):
            rows = order[step * config.batch_size:(step + 1) * config.batch_size]
            loss = torch.nn.functional.mse_loss(model(x[rows]), y[rows])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
    return model.eval()


def _episode(env, planners: list, seed: int, horizon: int, driver: StateMLP | None, beta: float = 0.0) -> dict[str, Any]:
    """One episode from `env.reset(seed)`: the planners label every state (mean and spread of their
    actions); the label mean is applied, or the MLP's action when `driver` is given (with probability
    1 - beta per step: DAgger's mixture)."""
    observation = env.reset(seed)
    rng = np.random.default_rng(seed)
    for i, planner in enumerate(planners):
        planner.reset(seed * 131 + i)
    states, labels, spreads, total = [], [], [], 0.0
    for _ in range(horizon):
        actions = np.stack([planner.act(observation) for planner in planners]) if planners else None
        if actions is not None:
            states.append(observation.state)
            labels.append(actions.mean(0))
            spreads.append(actions.var(0).sum() if len(planners) > 1 else 0.0)
        if driver is None or (actions is not None and rng.random() < beta):
            action = actions.mean(0)
        else:
            with torch.inference_mode():
                action = driver(torch.from_numpy(np.asarray(observation.state, np.float32))[None])[0].numpy()
        observation, reward, done, _ = env.step(action)
        total += reward
        if done:
            break
    return {"states": np.asarray(states, np.float32), "labels": np.asarray(labels, np.float32),
            "spread": float(np.mean(spreads)) if spreads else 0.0, "return": total}


def distill(config: DistillConfig, out: Path) -> dict[str, Any]:
    """Run the DAgger rounds, write the MLP and its summary to `out`; returns the summary."""
    from eval.suites.base import get_suite
    from eval.suites.experts.planner import PlanningExpert, load_experts_config

    start = time.perf_counter()
    experts = load_experts_config()
    env = get_suite("dmcontrol").make_env(config.task, cameras=(), image_size=0)
    planners = [PlanningExpert(env, config=experts.task(config.task), nthread=1) for _ in range(config.label_seeds)]
    states, labels, rounds = [], [], []
    model = None
    for round_ in range(config.rounds + 1):
        count = config.first_episodes if round_ == 0 else config.episodes
        episodes = [_episode(env, planners, BASE_SEED + round_ * 1000 + e, config.horizon, model, config.beta ** round_)
                    for e in range(count)]
        states += [e["states"] for e in episodes]
        labels += [e["labels"] for e in episodes]
        x, y = np.concatenate(states), np.concatenate(labels)
        model = train_mlp(x, y, config)
        rounds.append({"round": round_, "driver": "planners" if round_ == 0 else "mlp", "labels": int(len(x)),
                       "driver_return": float(np.mean([e["return"] for e in episodes])),
                       "label_spread": float(np.mean([e["spread"] for e in episodes])),
                       "action_variance": float(y.var(0).sum()), "seconds": time.perf_counter() - start})
        log.info("%s round %d: %s", config.task, round_, rounds[-1])
    eval_seeds = [BASE_SEED + 10_000 + i for i in range(config.eval_episodes)]
    mlp_returns = [_episode(env, [], seed, config.horizon, model)["return"] for seed in eval_seeds]
    planner_returns = [_episode(env, planners, seed, config.horizon, None)["return"] for seed in eval_seeds]
    for planner in planners:
        planner.close()
    env.close()
    x, y = np.concatenate(states), np.concatenate(labels)
    with torch.inference_mode():
        fit = float(((model(torch.from_numpy(x)).numpy() - y) ** 2).sum(1).mean())
    summary = {"config": asdict(config), "rounds": rounds, "eval_seeds": [eval_seeds[0], eval_seeds[-1]],
               "mlp_return": float(np.mean(mlp_returns)), "mlp_returns": mlp_returns,
               "planner_mean_return": float(np.mean(planner_returns)), "planner_mean_returns": planner_returns,
               "label_spread_over_action_variance": rounds[-1]["label_spread"] / max(rounds[-1]["action_variance"], 1e-9),
               "mlp_fit_over_action_variance": fit / max(float(y.var(0).sum()), 1e-9),
               "seconds": time.perf_counter() - start}
    save_mlp(model, out, summary)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Distil the DMControl planner into a deterministic state MLP (DAgger).")
    parser.add_argument("--task", required=True)
    parser.add_argument("--out", type=Path, default=None, help="default: eval/suites/experts/distilled/{task}")
    for name, default in asdict(DistillConfig(task="")).items():
        if name != "task":
            parser.add_argument(f"--{name.replace('_', '-')}", type=type(default), default=default)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(1)
    values = {k: v for k, v in vars(args).items() if k != "out"}
    summary = distill(DistillConfig(**values), args.out or distilled_folder(args.task))
    print(json.dumps({k: v for k, v in summary.items() if k not in ("rounds", "mlp_returns", "planner_mean_returns")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
