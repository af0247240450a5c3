"""Low-noise proxies of a frozen encoder on demos (`stp probe`): held-out action error and a state probe.

    stp probe --encoder SPEC [--encoder SPEC2 ...] --demos DIR --suite S [--task T] [--profile cpu] [--set k=v]

Both take seconds on cached embeddings and, unlike rollout success, hardly vary across seeds:
- held-out demo action error: the protocol's BC policy (same fused history, proprio, epochs, batch,
  lr as `stp bc`) trained on the first demo episodes, its MSE on the held-out episodes divided by
  the held-out actions' variance (1.0 = no better than predicting a constant);
- linear-probe R^2 of the privileged state (`observation.environment_state`) from the current
  frame's embeddings (cameras concatenated): ridge regression, cross-validated over episodes
  (grouped folds), the ridge strength chosen on each training fold by an inner cross-validation over its episodes;
  R^2 pooled over the folds and averaged over the state's non-constant dimensions.
Every table gets a `pixels` row (16x16 raw RGB, eval/controls.py) as the no-representation reference.
`stp bc` records the same action error (`heldout_action_error`) when the demo dataset holds more
episodes than the protocol's num_demos (the episodes after them are held out).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from eval.features import DemoData
from eval.suites.base import SuiteProtocol

log = logging.getLogger("stp.probe")

RIDGE_ALPHAS = tuple(10.0 ** k for k in range(-3, 5))
FOLDS = 5


def _ridge_path(x: np.ndarray, y: np.ndarray, alphas: Sequence[float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(weights (F, S), intercept (S,))] of ridge regression on standardised x for each alpha (one SVD)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)  # float32 SVDs failed to converge (gesdd)
    mean, std = x.mean(0), x.std(0) + 1e-8
    try:
        u, s, vt = np.linalg.svd((x - mean) / std, full_matrices=False)
    except np.linalg.LinAlgError:  # LAPACK's divide-and-conquer can fail where the slower QR iteration does not
        import scipy.linalg

        u, s, vt = scipy.linalg.svd((x - mean) / std, full_matrices=False, lapack_driver="gesvd")
    y_mean = y.mean(0)
    uty = u.T @ (y - y_mean)
    fits = []
    for alpha in alphas:
        weights = (vt.T @ ((s / (s ** 2 + alpha))[:, None] * uty)) / std[:, None]
        fits.append((weights, y_mean - mean @ weights))
    return fits


def _folds(groups: np.ndarray, folds: int) -> np.ndarray:
    """Each row's fold: whole groups (episodes) dealt round-robin."""
    unique = np.unique(groups)
    assignment = {g: i % min(folds, len(unique)) for i, g in enumerate(unique)}
    return np.array([assignment[g] for g in groups])


def _ridge_fit(x: np.ndarray, y: np.ndarray, groups: np.ndarray, alphas: Sequence[float] = RIDGE_ALPHAS) -> tuple[np.ndarray, np.ndarray]:
    """Ridge weights with alpha chosen by cross-validation over whole episodes of the training rows
    (rows of one episode are too alike for leave-one-row-out or GCV: they pick too little shrinkage)."""
    fold = _folds(groups, FOLDS)
    errors = np.zeros(len(alphas))
    for k in np.unique(fold):
        train, test = fold != k, fold == k
        for i, (weights, intercept) in enumerate(_ridge_path(x[train], y[train], alphas)):
            errors[i] += ((x[test] @ weights + intercept - y[test]) ** 2).sum()
    return _ridge_path(x, y, [alphas[int(np.argmin(errors))]])[0]


def linear_probe_r2(features: np.ndarray, targets: np.ndarray, groups: np.ndarray, folds: int = FOLDS) -> float:
    """Cross-validated R^2 of `targets` (N, S) from `features` (N, F), folds made of whole groups (episodes)."""
    features, targets = np.asarray(features, np.float64), np.asarray(targets, np.float64)
    groups = np.asarray(groups)
    keep = targets.std(0) > 1e-6
    targets = targets[:, keep]
    unique = np.unique(groups)
    if len(unique) < 2 or not keep.any():
        raise ValueError(f"a probe needs >= 2 episodes and a non-constant state (got {len(unique)} episodes)")
    fold = _folds(groups, folds)
    predictions = np.zeros_like(targets)
    for k in np.unique(fold):
        train, test = fold != k, fold == k
        if len(np.unique(groups[train])) >= 2:
            weights, intercept = _ridge_fit(features[train], targets[train], groups[train])
        else:  # one training episode (a 2-episode probe): no inner folds, a fixed alpha
            weights, intercept = _ridge_path(features[train], targets[train], RIDGE_ALPHAS[:1])[0]
        predictions[test] = features[test] @ weights + intercept
    sse = ((targets - predictions) ** 2).sum(0)
    sst = ((targets - targets.mean(0)) ** 2).sum(0)
    return float(np.mean(1.0 - sse / sst))


def split_episodes(demos: DemoData, heldout: int) -> tuple[DemoData, DemoData]:
    """(the first episodes, the last `heldout` episodes)."""
    episodes = torch.unique_consecutive(demos.episode_index)
    if not 0 < heldout < len(episodes):
        raise ValueError(f"cannot hold out {heldout} of {len(episodes)} episodes")
    train = torch.isin(demos.episode_index, episodes[:-heldout])
    return demos.select(train), demos.select(~train)


def heldout_action_error(train: DemoData, heldout: DemoData, cameras: Sequence[str], protocol: SuiteProtocol,
                         seed: int = 0) -> float:
    """Train the protocol's BC policy on `train` (as `stp bc` does) and return its action error on `heldout`."""
    from eval.bc import train_bc
    from eval.policy import action_error, make_policy

    torch.manual_seed(seed)
    inputs = train.inputs(cameras, protocol.history_window, protocol.use_proprio)
    policy = make_policy(protocol.bc_policy, inputs.shape[1], train.actions.shape[1], protocol.bc_small_init)
    train_bc(inputs.__getitem__, train.actions, policy, [{"params": policy.parameters(), "lr": protocol.bc_lr}],
             protocol.bc_epochs, protocol.bc_batch_size, seed, [], lambda *_: None, desc=None)
    held = heldout.inputs(cameras, protocol.history_window, protocol.use_proprio)
    return action_error(policy, held, heldout.actions)


def demo_states(root: str | Path, demos: DemoData) -> np.ndarray:
    """The privileged state of `demos`' rows (observation.environment_state; a DataError without it)."""
    from eval.controls import ControlEncoder
    from stp.data.lerobot import open_dataset

    return ControlEncoder("state").embed_dataset(open_dataset(root), "").numpy()[demos.rows.numpy()]


def probe_encoder(spec: str, root: Path, task: str, protocol: SuiteProtocol, heldout: int, cache_dir: Path | None = None,
                  name: str = "", seed: int = 0) -> dict[str, Any]:
    """Both proxies of one encoder on one task's demos."""
    from eval.bc import build_encoder, view_sets
    from eval.features import load_demos

    encoder, info = build_encoder(spec, protocol.encoder_image_size, name)
    demos = load_demos(encoder, root, protocol.cameras, cache_dir, info["hash"], progress=False, task=task)
    views = view_sets(protocol, encoder)
    state = demo_states(root, demos)
    train, held = split_episodes(demos, heldout)
    errors = [heldout_action_error(train, held, cameras, protocol, seed) for cameras in views]
    features = torch.cat([demos.embeddings[c] for c in dict.fromkeys(c for view in views for c in view)], dim=1).numpy()
    return {"encoder": info["name"], "hash": info["hash"], "task": task, "episodes": demos.num_episodes,
            "heldout_episodes": heldout, "frames": int(len(demos.actions)), "heldout_action_error": float(np.mean(errors)),
            "probe_r2": linear_probe_r2(features, state, demos.episode_index.numpy()), "probe_dims": int(state.shape[1])}


def run_probe(encoders: Sequence[str], demos: str, suite: str, tasks: Sequence[str] = (), profile: str = "cpu",
              overrides: Sequence[str] = (), heldout_fraction: float = 0.2, names: Sequence[str] = (),
              cache_dir: str = "", seed: int = 0) -> list[dict[str, Any]]:
    """One row per (task, encoder), with a `pixels` row per task when it was not asked for."""
    from eval.bc import BCConfig, demo_root, load_protocol
    from stp.data.lerobot import open_dataset

    protocol = load_protocol(BCConfig(encoder="", demos=demos, suite=suite, profile=profile, protocol_overrides=tuple(overrides)))
    specs = list(encoders) + ([] if "pixels" in encoders else ["pixels"])
    names = list(names) + [""] * (len(specs) - len(names))
    rows = []
    for task in tasks or protocol.tasks:
        root = demo_root(demos, task)
        episodes = open_dataset(root).meta.total_episodes
        heldout = max(1, int(round(heldout_fraction * episodes)))
        for spec, name in zip(specs, names):
            row = probe_encoder(spec, root, task, protocol, heldout, Path(cache_dir) if cache_dir else None, name, seed)
            log.info("%s %s: action error %.3f, probe R^2 %.3f", task, row["encoder"], row["heldout_action_error"], row["probe_r2"])
            rows.append({"suite": suite, "profile": profile, **row})
    return rows


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| task | encoder | held-out action error (MSE / var) | state probe R^2 | episodes (held out) |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['encoder']} | {r['heldout_action_error']:.3f} | {r['probe_r2']:.3f} | "
                     f"{r['episodes']} ({r['heldout_episodes']}) |")
    return "\n".join(lines)


STP_COMMANDS = {"probe": "register"}  # the `stp` subcommands of this module (stp/registry.py)


def register(parser: argparse.ArgumentParser) -> None:
    """Print the held-out demo action error and the linear state-probe R^2 of frozen encoders on demos."""
    parser.add_argument("--encoder", action="append", required=True, help="encoder spec (repeatable): checkpoint, FORMAT:PATH, "
                        "random:ARCH, state, blind, pixels; a pixels row is always added")
    parser.add_argument("--name", action="append", default=[], help="row name of each --encoder, in order")
    parser.add_argument("--demos", required=True, help="a LeRobot demo dataset, or a folder of them per task")
    parser.add_argument("--suite", required=True)
    parser.add_argument("--task", action="append", default=[], help="task (default: the protocol's)")
    parser.add_argument("--profile", default="cpu")
    parser.add_argument("--set", action="append", default=[], dest="overrides", help="protocol override KEY=VALUE")
    parser.add_argument("--heldout-fraction", type=float, default=0.2, help="share of the episodes held out for the action error")
    parser.add_argument("--seed", type=int, default=0, help="the action-error policy's seed (the proxies hardly vary with it)")
    parser.add_argument("--cache-dir", default="", metavar="DIR", help="embedding cache (as stp bc's cache_dir; default none)")
    parser.add_argument("--json", default="", help="also write the rows to this JSON file")
    parser.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from stp.io import write_text_atomic

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(1)
    rows = run_probe(args.encoder, args.demos, args.suite, args.task, args.profile, args.overrides, args.heldout_fraction,
                     args.name, args.cache_dir, args.seed)
    print(markdown(rows))
    if args.json:
        write_text_atomic(Path(args.json), json.dumps(rows, indent=1))
    return 0
