"""The time estimate per stage from measured unit costs (configs/benchmark/costs.yaml), and their measurement."""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from eval.benchmark.config import MASKVIT, BenchmarkConfig, same_images, suite_protocol


# docs/maskvit.md, Commands (2-core AMD EPYC, shared): videos 105 s + tokenizer 87 s + 2985 s per 800 transformer
# steps, so 3 x 2985 s for the CPU profile's 2400 (configs/maskvit/cpu.yaml)
MASKVIT_SECONDS = 105.0 + 87.0 + 3 * 2985.0


def estimate(cfg: BenchmarkConfig, costs: dict[str, float]) -> list[tuple[str, float]]:
    """(stage, seconds) from unit costs: seconds per recorded corpus frame / expert demo step / env step in BC
    evaluation (per suite, `{suite}_frame`, `{suite}_demo_step`, `{suite}_eval_step`), per pre-training step
    (`pretrain_step_{objective}`), per embedded demo frame (`encode_image`), per MaskViT run (`maskvit`).
    Upper bounds where episodes end early (successes, kitchen holds); BC training itself (seconds) is left out."""
    from eval.bc import evaluation_epochs

    rows = []
    for part in cfg.corpus:
        frames = len(part.tasks) * part.episodes * part.horizon
        rows.append((f"corpus-{part.suite}", frames * costs[f"{part.suite}_frame"] / cfg.workers))
    for run in cfg.suites:
        p = suite_protocol(cfg, run)
        rows.append((f"demos-{run.suite}", len(run.tasks or p.tasks) * p.num_demos * p.horizon * costs[f"{run.suite}_demo_step"] / cfg.workers))
    for run in cfg.suites:
        p = suite_protocol(cfg, run)
        if cfg.sizing.enabled:
            steps = min(cfg.sizing.tasks, len(run.tasks or p.tasks)) * cfg.sizing.episodes * p.horizon * len(
                evaluation_epochs(p.bc_epochs, p.bc_eval_every))
            rows.append((f"sizing-{run.suite}", steps * costs[f"{run.suite}_eval_step"]))
    from stp.config import load_config
    from stp.train_config import TrainConfig

    for objective in ("mae", "stp"):
        steps = load_config(TrainConfig, cfg.pretrain[objective], cfg.pretrain_overrides).max_steps
        rows.append((f"pretrain-{objective}", steps * costs[f"pretrain_step_{objective}"]))
        post = load_config(TrainConfig, cfg.post_pretrain[objective], cfg.pretrain_overrides + cfg.post_pretrain_overrides).max_steps
        rows.append((f"post-pretrain-{objective} (x{len(cfg.suites)} suites)", len(cfg.suites) * post * costs[f"pretrain_step_{objective}"]))
    if cfg.controls.positive:
        positive = load_config(TrainConfig, cfg.controls.positive, cfg.controls.positive_overrides)
        share = positive.batch_size / cfg.images_per_step  # a full-token image vs MAE's (a quarter of the tokens): an underestimate
        rows.append((f"positive-control (x{len(cfg.suites)} suites)",
                     len(cfg.suites) * positive.max_steps * share * costs["pretrain_step_mae"]))
    if cfg.maskvit:
        rows.append((MASKVIT, costs[MASKVIT]))
    encoders = 5 + int(cfg.maskvit) + int(bool(cfg.controls.positive))
    for run in cfg.suites:
        p = suite_protocol(cfg, run)
        frames = len(run.tasks or p.tasks) * p.num_demos * p.horizon * len(p.cameras)
        rows.append((f"embed-{run.suite} ({encoders} encoders x <= {frames} demo frames)",
                     encoders * frames * costs["encode_image"] / cfg.workers))  # torch runs the encoder on every core
    for run in cfg.suites:
        p = suite_protocol(cfg, run)
        evaluations = len(evaluation_epochs(p.bc_epochs, p.bc_eval_every))
        episodes = run.episode_cap(cfg.sizing) if cfg.sizing.enabled else p.episodes
        steps = len(run.tasks or p.tasks) * len(run.seeds or p.seeds) * evaluations * episodes * p.horizon
        render_only = costs[f"{run.suite}_eval_step"] - len(p.cameras) * costs["encode_image"]  # state / blind: no encoder
        rows.append((f"bc-{run.suite} ({encoders} encoders + {len(cfg.controls.rows)} controls, <= {episodes} episodes)",
                     steps * (encoders * costs[f"{run.suite}_eval_step"] + len(cfg.controls.rows) * max(0.0, render_only))))
    return rows + proxy_rows(cfg, costs, encoders)


def proxy_rows(cfg: BenchmarkConfig, costs: dict[str, float], encoders: int) -> list[tuple[str, float]]:
    """(stage, seconds) of the proxy demos and `stp probe` of every encoder and pre-training checkpoint."""
    from stp.config import load_config
    from stp.train_config import TrainConfig

    rows: list[tuple[str, float]] = []
    if cfg.proxies.enabled:
        checkpoints = sum(load_config(TrainConfig, cfg.pretrain[o], cfg.pretrain_overrides).max_steps
                          // load_config(TrainConfig, cfg.pretrain[o], cfg.pretrain_overrides).checkpoint_every
                          for o in ("mae", "stp"))
        for run in cfg.suites:
            p = suite_protocol(cfg, run)
            tasks = min(cfg.proxies.tasks, len(run.tasks or p.tasks))
            demo_steps = tasks * cfg.proxies.episodes * p.horizon
            rows.append((f"proxy-demos-{run.suite}", demo_steps * costs[f"{run.suite}_demo_step"] / cfg.workers))
            probed = checkpoints + encoders - 2  # the curves' checkpoints include the final MAE and STP
            rows.append((f"proxies-{run.suite} ({probed} encoders x <= {demo_steps * len(p.cameras)} frames)",
                         probed * demo_steps * len(p.cameras) * costs["encode_image"] / cfg.workers))
    return rows


CLOCK = time.process_time  # this process' CPU seconds: what a quiet core would take, whatever the machine's load


def measure_costs(cfg: BenchmarkConfig, steps: int = 10) -> dict[str, float]:
    """Unit costs for `estimate`, in CPU seconds of one process (run it with OMP_NUM_THREADS=1): env steps with
    renders, experts, corpus motions, the frozen encoder per image and a pre-training step of each objective.
    CPU time, not wall time, so that a shared machine's load does not inflate them (renderer threads count)."""
    import torch

    from eval.suites.motions import split_task

    torch.set_num_threads(1)
    costs = {"encode_image": encoder_cost(cfg)}
    for run in cfg.suites:
        protocol = suite_protocol(cfg, run)
        task = (run.tasks or protocol.tasks)[0]
        env_step = step_cost(cfg, run.suite, task, "random", steps=steps)
        costs[f"{run.suite}_eval_step"] = env_step / max(1, cfg.workers) + len(protocol.cameras) * costs["encode_image"]
        costs[f"{run.suite}_demo_step"] = step_cost(cfg, run.suite, task, "expert", steps=steps)
    for part in cfg.corpus:
        by_motion = {}
        for task in part.tasks:
            by_motion.setdefault(split_task(task)[1], task)
        measured = {m: step_cost(cfg, f"{part.suite}-corpus", t, m, part.action_noise, steps) for m, t in by_motion.items()}
        costs[f"{part.suite}_frame"] = float(np.mean([measured[split_task(t)[1]] for t in part.tasks]))
    for objective in ("mae", "stp"):
        costs[f"pretrain_step_{objective}"] = pretrain_step_cost(cfg, objective)
    return costs


def encoder_cost(cfg: BenchmarkConfig) -> float:
    """CPU seconds per image of the random-init encoder at `stp bc`'s default precision."""
    import torch

    from eval.bc import BCConfig
    from stp.formats import load_encoder
    from stp.precision import resolve_precision

    encoder = load_encoder(f"random:{cfg.random_arch}:{cfg.image_size}")
    encoder.set_precision(resolve_precision(BCConfig.amp, "cpu"))  # what `stp bc` runs at by default
    images = torch.rand(8, 3, cfg.image_size, cfg.image_size)
    with torch.no_grad():
        encoder(images)
        start = CLOCK()
        encoder(images)
    return (CLOCK() - start) / len(images)


def step_cost(cfg: BenchmarkConfig, suite_name: str, task: str, act: str, noise: float = 0.0, steps: int = 10) -> float:
    """CPU seconds per env step with renders: random actions, or the expert's (`act="expert"`, and corpus suites)."""
    from eval.suites.base import get_suite

    suite = get_suite(suite_name)
    protocol = suite.protocol(cfg.profile)
    with suite.make_env(task, cameras=tuple(protocol.cameras) if "corpus" not in suite_name else None,
                        image_size=cfg.image_size, render=protocol.render) as env:
        expert = suite.make_expert(env, action_noise=noise) if act == "expert" or "corpus" in suite_name else None
        observation = env.reset(cfg.corpus[0].base_seed)
        if expert is not None:
            expert.reset(cfg.corpus[0].base_seed)
        rng = np.random.default_rng(0)
        start = CLOCK()
        for _ in range(steps):
            action = expert.act(observation) if expert is not None else rng.uniform(env.action_low, env.action_high)
            observation, _, done, _ = env.step(action)
            if done:
                observation = env.reset(cfg.corpus[0].base_seed)
        return (CLOCK() - start) / steps


def pretrain_step_cost(cfg: BenchmarkConfig, objective: str) -> float:
    """CPU seconds of one pre-training step of `objective` at the benchmark's batch (mean of steps 2-4)."""
    import torch

    from stp.config import load_config
    from stp.precision import autocast, resolve_precision
    from stp.pretrain import build_model
    from stp.train_config import TrainConfig

    train = load_config(TrainConfig, cfg.pretrain[objective], cfg.pretrain_overrides)
    model = build_model(train)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    batch_size = same_images(cfg, objective)
    frames = torch.rand(batch_size, train.data.num_frames, 3, cfg.image_size, cfg.image_size)
    batch = {"frames": frames, "mask_noise": torch.rand(batch_size, train.data.num_frames, model.num_patches)}
    times = []
    for _ in range(4):
        start = CLOCK()
        with autocast(resolve_precision(train.amp, "cpu"), "cpu"):
            loss = model(batch)["loss"]
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        times.append(CLOCK() - start)
    return float(np.mean(times[1:]))


def estimate_section(configs: Sequence[tuple[str, BenchmarkConfig]], costs_name: str = "benchmark/costs") -> list[str]:
    """Markdown: the per-stage estimate of each (label, config) from the measured unit costs."""
    from stp.config import resolve_config_path

    header = resolve_config_path(costs_name).read_text().splitlines()[0].lstrip("# ")
    costs = read_costs(costs_name)
    lines = ["## Time estimate per stage", "",
             f"Unit costs {header} (CPU seconds of one process, so the machine's load does not inflate them); "
             "`--estimate` turns them into minutes. Upper bounds (episodes that end early cost less); process start-up, "
             f"BC training and the report are left out; maskvit is docs/maskvit.md's figure ({MASKVIT_SECONDS / 60:.0f} min: "
             "videos 105 s + tokenizer 87 s + 3 x the 2985 s measured for 800 of the profile's 2400 transformer steps), "
             "not measured here.", ""]
    for label, cfg in configs:
        rows = estimate(cfg, costs)
        lines += [f"{label}:", "", "| stage | minutes |", "|---|---|"]
        lines += [f"| {stage} | {seconds / 60:.1f} |" for stage, seconds in rows]
        lines += [f"| **total** | **{sum(s for _, s in rows) / 60:.1f}** |", ""]
    return lines


def read_costs(name: str) -> dict[str, float]:
    from stp.config import read_yaml, resolve_config_path

    costs = {k: float(v) for k, v in read_yaml(resolve_config_path(name)).items()}
    costs.setdefault(MASKVIT, MASKVIT_SECONDS)
    return costs
