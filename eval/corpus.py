"""The default pre-training corpus: which MetaWorld tasks and episodes make it, and building it.

Noisy MetaWorld experts on tasks other than the evaluation ones, every episode kept. Where it lives
is stp/data/corpus.py (the data layer); this module is registered there as the corpus builder
(entry point `stp.corpus`), so `stp pretrain` without data renders it on first use.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any, Sequence

from eval.collect import collect_demos, demo_summary
from eval.suites.base import RenderConfig
from stp.data.corpus import default_corpus_root
from stp.data.lerobot import is_dataset
from stp.errors import ConfigError

log = logging.getLogger("stp.demos")

# Twelve tasks with varied objects and motions. None shares its object with an evaluation
# task (assembly/disassemble, bin-picking, button-press-topdown(-wall), drawer-open/close, hammer).
CORPUS_TASKS: tuple[str, ...] = (
    "basketball", "box-close", "coffee-push", "dial-turn", "door-open", "faucet-open",
    "lever-pull", "pick-place", "plate-slide", "push", "sweep-into", "window-open",
)
CORPUS_EPISODES = 4  # per task
CORPUS_HORIZON = 150  # steps at most; noisy experts solve these tasks in ~40-140 steps
CORPUS_STOP_AFTER_SUCCESS = 10  # a video of a finished task is a still image: stop soon after
CORPUS_NOISE = 0.3  # Gaussian action noise (actions in [-1, 1]): varied motion, most still succeed
CORPUS_IMAGE_SIZE = 112
CORPUS_SEED = 10_000  # seeds disjoint from the evaluation seeds (100-400)


def held_out_tasks() -> set[str]:
    """MetaWorld's evaluation tasks and the tasks sharing their objects (MetaWorldSuite.held_out_tasks)."""
    from eval.suites.base import get_suite

    return get_suite("metaworld").held_out_tasks()


def corpus_tasks() -> tuple[str, ...]:
    """The corpus' tasks; asserts that no evaluation task (or close variant) is among them."""
    overlap = set(CORPUS_TASKS) & held_out_tasks()
    if overlap:
        raise ConfigError(f"corpus tasks {sorted(overlap)} overlap the evaluation tasks")
    return CORPUS_TASKS



def build_corpus(
    root: str | Path | None = None,
    tasks: Sequence[str] | None = None,
    episodes: int = CORPUS_EPISODES,
    horizon: int = CORPUS_HORIZON,
    image_size: int = CORPUS_IMAGE_SIZE,
    workers: int = 2,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Render the corpus (every episode kept, success or not) into one LeRobot dataset."""
    tasks = corpus_tasks() if tasks is None else tuple(tasks)
    overlap = set(tasks) & held_out_tasks()
    if overlap:
        raise ConfigError(f"the corpus must not contain evaluation tasks; got {sorted(overlap)}")
    return collect_demos(
        "metaworld", tasks, default_corpus_root() if root is None else root, num_episodes=episodes,
        base_seed=CORPUS_SEED, cameras=("top_cap2",), image_size=image_size, render=RenderConfig(),
        action_noise=CORPUS_NOISE, horizon=horizon, stop_after_success=CORPUS_STOP_AFTER_SUCCESS,
        workers=workers, keep_failed=True, overwrite=overwrite, progress=progress,
    )


def ensure_corpus(root: str | Path | None = None, workers: int = 2) -> Path:
    """The default corpus' root, rendered on first use (a few minutes on 2 cores) and cached."""
    root = (default_corpus_root() if root is None else Path(root)).expanduser().resolve()
    summary = demo_summary(root)
    if summary is not None:
        spec = summary.get("spec", {})
        if spec.get("action_noise") != CORPUS_NOISE or spec.get("horizon") != CORPUS_HORIZON:
            log.warning("%s was rendered with other corpus settings (%s); `stp demos --corpus --overwrite` rebuilds it",
                        root, spec)
    if not is_dataset(root):
        # Said on stderr whatever the log level: the first pre-training would otherwise sit silent for a minute.
        print(f"building the default pre-training corpus in {root} (first use only: {len(CORPUS_TASKS) * CORPUS_EPISODES} "
              f"noisy-expert episodes of {len(CORPUS_TASKS)} MetaWorld tasks, about 1-2 min on 2 CPU cores; "
              "cached for every later run)", file=sys.stderr, flush=True)
        try:
            build_corpus(root, workers=workers)
        except FileExistsError:  # another process finished it while we waited for the lock
            pass
    return root
