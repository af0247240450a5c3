"""Seed checks: no corpus or demo episode seed is one that a BC evaluation (or the sizing stage) resets with."""

from __future__ import annotations

from eval.benchmark.config import BenchmarkConfig, suite_protocol
from stp.errors import ConfigError


def evaluation_seeds(cfg: BenchmarkConfig) -> set[int]:
    """Every episode seed any BC evaluation (or the sizing stage) of this benchmark can reset with."""
    seeds = set()
    for run in cfg.suites:
        protocol = suite_protocol(cfg, run)
        episodes = max(protocol.episodes, run.episode_cap(cfg.sizing), cfg.sizing.episodes)
        for base in run.seeds or protocol.seeds:
            seeds.update(range(int(base), int(base) + episodes))
    return seeds


def demo_seeds(cfg: BenchmarkConfig, run) -> set[int]:
    """The seeds the benchmark's `stp demos` of a suite may try (from the run's demo_base_seed)."""
    from eval.suites.base import max_demo_attempts

    return set(range(run.demo_base_seed, run.demo_base_seed + max_demo_attempts(suite_protocol(cfg, run).num_demos)))


def check_corpus(cfg: BenchmarkConfig) -> None:
    """Every corpus task:motion exists, none is an evaluation task (MetaWorld: nor shares its object), no corpus seed
    is an evaluation seed."""
    from eval.suites.base import get_suite, max_demo_attempts
    from eval.suites.motions import split_task

    evaluation = evaluation_seeds(cfg)
    for part in cfg.corpus:
        corpus_suite = get_suite(f"{part.suite}-corpus")
        unknown = [t for t in part.tasks if t not in corpus_suite.available_tasks()]
        if unknown:  # before any stage runs, not at the part's turn
            raise ConfigError(f"corpus part {part.suite}: unknown task:motion {unknown}; expected some of "
                              f"{', '.join(corpus_suite.available_tasks())}")
        held = get_suite(part.suite).held_out_tasks()
        bad = sorted({split_task(t)[0] for t in part.tasks} & held)
        if bad:
            raise ConfigError(f"corpus part {part.suite}: tasks {bad} are (or share objects with) evaluation tasks")
        seeds = set(range(part.base_seed, part.base_seed + max_demo_attempts(part.episodes)))
        if seeds & evaluation:
            raise ConfigError(f"corpus part {part.suite}: base_seed {part.base_seed} reaches evaluation seeds "
                              f"{sorted(seeds & evaluation)[:5]}")
    for run in cfg.suites:
        demo = demo_seeds(cfg, run)
        if demo & evaluation:
            raise ConfigError(f"suites {run.suite}: demo_base_seed {run.demo_base_seed} reaches evaluation seeds "
                              f"{sorted(demo & evaluation)[:5]}")
    if cfg.proxies.enabled:
        probe = set(range(cfg.proxies.base_seed, cfg.proxies.base_seed + max_demo_attempts(cfg.proxies.episodes)))
        for run in cfg.suites:
            bad = probe & (evaluation | demo_seeds(cfg, run))
            if bad:
                raise ConfigError(f"proxies: base_seed {cfg.proxies.base_seed} reaches {run.suite}'s demo or evaluation "
                                  f"seeds {sorted(bad)[:5]}")
