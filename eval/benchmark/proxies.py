"""The benchmark page's proxies: every encoder's `stp probe` numbers beside its rollout success, their rank
correlation, and the proxy curves over the pre-training checkpoints (from {out}/proxies/{suite}.json)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Callable

import numpy as np

CURVE_NAME = re.compile(r"^(?P<objective>[a-z]+)@(?P<step>\d+)$")  # a curve point's row name: OBJECTIVE@STEP
PROXIES = (("probe_r2", "state probe R^2"), ("heldout_action_error", "held-out action error (MSE / var)"))


def read_proxies(out: Path) -> dict[str, list[dict[str, Any]]]:
    """suite -> `stp probe`'s rows (one per task and encoder) of its curves_{suite}.json and {suite}.json."""
    found: dict[str, list[dict[str, Any]]] = {}
    for path in sorted((out / "proxies").glob("*.json"), key=lambda p: not p.stem.startswith("curves_")):
        found.setdefault(path.stem.removeprefix("curves_"), []).extend(json.loads(path.read_text()))
    return found


def by_encoder(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """encoder -> each proxy's mean over the probed tasks."""
    names = list(dict.fromkeys(r["encoder"] for r in rows))
    return {n: {key: float(np.mean([r[key] for r in rows if r["encoder"] == n])) for key, _ in PROXIES} for n in names}


def final_success(out: Path, suite: str, tasks: set[str] | None = None) -> dict[str, float]:
    """encoder (BC folder name) -> mean of its last evaluations on `tasks` (default: all; the rollout numbers the
    proxies stand for)."""
    from eval.records import load_records

    success = {}
    for path in sorted((out / "bc" / suite).glob("*/results.jsonl")):
        records = [r for r in load_records(path) if tasks is None or r.task in tasks]
        if records:
            last = max(r.epoch for r in records)
            success[path.parent.name] = float(np.mean([r.value for r in records if r.epoch == last]))
    return success


def spearman(x: list[float], y: list[float]) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(x, y)[0]) if len(x) >= 3 and len(set(x)) > 1 and len(set(y)) > 1 else float("nan")


def proxy_lines(out: Path, rel: Callable[[Path], str]) -> list[str]:
    """Markdown: per suite, each encoder's proxies and success, their rank correlations, and the curves' plot."""
    proxies = read_proxies(out)
    if not proxies:
        return []
    lines = ["", "## Proxies (`stp probe`: held-out demo action error, linear state-probe R^2)", "",
             "On each suite's proxy demos (their own episode seeds; `proxy_demos/`), the mean over the probed tasks. "
             "Success: the same encoder's last BC evaluation on those tasks. Spearman: the rank correlation across the "
             "encoders with a BC row (R^2 with success; the action error's with success is expected negative). "
             "`OBJECTIVE@STEP` rows are the pre-training checkpoints (the curves below).", ""]
    for suite, rows in proxies.items():
        means = by_encoder(rows)
        success = final_success(out, suite, {r["task"] for r in rows})
        for objective, points in curves(rows).items():  # the curve's last checkpoint is the encoder BC evaluated
            if objective in success:
                success[f"{objective}@{points[-1][0]}"] = success.pop(objective)
        lines += [f"{suite} ({', '.join(dict.fromkeys(r['task'] for r in rows))}; "
                  f"{rows[0]['episodes']} episodes, {rows[0]['heldout_episodes']} held out):", "",
                  "| encoder | state probe R^2 | held-out action error | success (last) |", "|---|---|---|---|"]
        for name, m in means.items():
            s = success.get(name)
            lines.append(f"| {name} | {m['probe_r2']:.3f} | {m['heldout_action_error']:.3f} | {'-' if s is None else f'{s:.1f}'} |")
        paired = [n for n in means if n in success]
        rho = {key: spearman([means[n][key] for n in paired], [success[n] for n in paired]) for key, _ in PROXIES}
        lines += ["", f"Spearman with success over {len(paired)} encoders: R^2 {rho['probe_r2']:+.2f}, "
                  f"action error {rho['heldout_action_error']:+.2f}.", ""]
    records = sorted((out / "proxies").glob("*.json"))
    lines += ["Records (`stp probe --json`): " + ", ".join(f"[{r.name}]({rel(r)})" for r in records) + ".", ""]
    plot = out / "proxies" / "curves.png"
    if plot_curves(proxies, plot):
        lines += [f"![proxy curves]({rel(plot)})", "", *budget_lines(proxies)]
    return lines


def budgets(proxies: dict[str, list[dict[str, Any]]], baseline: str = "random-init",
            target: str = "state-supervised") -> list[dict[str, Any]]:
    """Per suite and objective: the state-probe R^2 gain over `baseline` at the last checkpoint (`step`), its
    least-squares slope per doubling of the steps, the positive control's gain (`goal`), and `reached` (the first
    checkpoint at the goal) or `needed` (the steps at which that trend would reach it: an extrapolation of the
    measured curve, not a measurement; None when it does not on this trend)."""
    found = []
    for suite, rows in proxies.items():
        means = by_encoder(rows)
        if baseline not in means:
            continue
        base = means[baseline]["probe_r2"]
        goal = means[target]["probe_r2"] - base if target in means else float("nan")
        for objective, points in curves(rows).items():
            steps = np.array([p[0] for p in points], dtype=float)
            gains = np.array([p[1]["probe_r2"] - base for p in points])
            slope = float(np.polyfit(np.log2(steps), gains, 1)[0]) if len(points) >= 2 else float("nan")
            reached = int(steps[np.argmax(gains >= goal)]) if np.isfinite(goal) and gains[-1] >= goal else None
            needed = float(steps[-1] * 2 ** ((goal - gains[-1]) / slope)) if reached is None and np.isfinite(goal) and slope > 0 else None
            found.append({"suite": suite, "objective": objective, "step": int(steps[-1]), "gain": float(gains[-1]),
                          "slope": slope, "goal": goal, "reached": reached, "needed": needed})
    return found


def budget_lines(proxies: dict[str, list[dict[str, Any]]], baseline: str = "random-init",
                 target: str = "state-supervised") -> list[str]:
    """Markdown: the table of `budgets`."""
    lines = ["Pre-training budget from the curves (state-probe R^2 gain over random init; the steps at which the "
             "log-linear trend of the checkpoints reaches the positive control's gain are extrapolated, not measured):", "",
             "| suite | objective | gain at the last checkpoint | slope per doubling of steps | positive control's gain | steps to reach it (extrapolated) |",
             "|---|---|---|---|---|---|"]
    for b in budgets(proxies, baseline, target):
        lines.append(f"| {b['suite']} | {b['objective']} | {b['gain']:+.3f} | {b['slope']:+.4f} | {b['goal']:+.3f} | {budget_text(b)} |")
    return lines


def budget_text(b: dict[str, Any]) -> str:
    if b["reached"] is not None:
        return f"reached by step {b['reached']}"
    if b["needed"] is not None:
        return f"{b['needed']:,.0f}"
    return "not reached on this trend" if np.isfinite(b["goal"]) else "-"


def curves(rows: list[dict[str, Any]]) -> dict[str, list[tuple[int, dict[str, float]]]]:
    """objective -> [(step, proxies)] from the OBJECTIVE@STEP rows, by step."""
    found: dict[str, list[tuple[int, dict[str, float]]]] = {}
    for name, m in by_encoder(rows).items():
        match = CURVE_NAME.match(name)
        if match:
            found.setdefault(match["objective"], []).append((int(match["step"]), m))
    return {k: sorted(v, key=lambda p: p[0]) for k, v in found.items()}


def plot_curves(proxies: dict[str, list[dict[str, Any]]], path: Path, references: tuple[str, ...] = (
        "random-init", "state-supervised", "pixels (control)")) -> bool:
    """One column per suite, one row per proxy: MAE and STP against pre-training steps, the reference rows as
    horizontal lines. False (nothing drawn) when no suite has curve points."""
    if not any(curves(rows) for rows in proxies.values()):
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suites = list(proxies)
    fig, axes = plt.subplots(len(PROXIES), len(suites), figsize=(4.2 * len(suites), 6.4), squeeze=False)
    for column, suite in enumerate(suites):
        means = by_encoder(proxies[suite])
        for row, (key, label) in enumerate(PROXIES):
            ax = axes[row][column]
            for objective, points in curves(proxies[suite]).items():
                ax.plot([p[0] for p in points], [p[1][key] for p in points], marker="o", label=objective.upper())
            for style, name in zip(("--", ":", "-."), references):
                if name in means:
                    ax.axhline(means[name][key], linestyle=style, color="grey", label=name)
            ax.set_title(f"{suite}: {label}", fontsize=9)
            ax.set_xlabel("pre-training step")
            ax.grid(alpha=0.3)
            if row == 0 and column == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
