"""The Suite interface every benchmark implements once (MetaWorld, DMControl, Franka Kitchen).

A suite knows its tasks, builds seeded single-task environments that render camera images,
provides an expert for demonstrations where one exists, and states its evaluation protocol.
Everything downstream (demos, embedding cache, BC, rollouts, reports) talks only to this
interface, so no suite-specific branch appears in the shared loops.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stp.registry import Registry


# Demo seeds start here: above every protocol's evaluation seeds (100-324 MetaWorld / DMControl, 123-174
# kitchen), the default corpus' (10_000 + attempts) and MaskViT's videos (1000 + episodes).
DEMO_BASE_SEED = 100_000
VIEW_MODES = ("per_view", "concat")


@dataclass(frozen=True)
class RenderConfig:
    """Renderer settings; the same values must be used for demos and evaluation."""

    shadows: bool = False
    reflections: bool = False


@dataclass
class SuiteProtocol:
    """A suite's evaluation protocol (loaded from configs/suites/{suite}/{profile}.yaml).

    `seeds` are base seeds: episode `ep` of base seed `s` uses seed `s + ep`.
    `metric` is "success" (success at the last step, the reference metric) or
    "score" (episode return / 10, DMControl).
    `image_size` is the render size of demos and rollouts; `encoder_image_size` the input size that
    every encoder of a comparison is loaded at (checkpoints' position embeddings resampled, random
    inits built at it), so all see the same pixels and the same number of tokens.
    `demo_base_seed`: demos use seeds demo_base_seed, +1, ... (failures skipped), far from every
    evaluation seed; `stp bc` refuses demos whose episode seeds are evaluation seeds.
    `views`: "per_view" trains one policy per camera and reports the mean over the views (R3M's
    kitchen protocol); "concat" concatenates the views' features into one policy.
    `bc_small_init`: the policy's "make weights small" rule (eval/policy.py); "" = its reference's.
    """

    suite: str
    tasks: tuple[str, ...]
    cameras: tuple[str, ...]
    image_size: int
    history_window: int
    use_proprio: bool
    seeds: tuple[int, ...]
    episodes: int
    horizon: int
    metric: str
    num_demos: int
    render: RenderConfig = field(default_factory=RenderConfig)
    encoder_image_size: int = 224
    demo_base_seed: int = DEMO_BASE_SEED
    views: str = "concat"
    # BC training (STP paper Table 6).
    bc_epochs: int = 100
    bc_batch_size: int = 256
    bc_lr: float = 1e-3
    bc_eval_every: int = 5
    bc_policy: str = "mlp3_relu"
    bc_small_init: str = ""
    finetune_batch_size: int = 64
    finetune_lr: float = 5e-5

    def validate(self) -> None:
        if self.metric not in ("success", "score"):
            raise ValueError(f"metric must be 'success' or 'score', got {self.metric!r}")
        if self.history_window < 1 or self.episodes < 1 or self.horizon < 1 or self.encoder_image_size < 1:
            raise ValueError("history_window, episodes, horizon and encoder_image_size must be >= 1")
        if not self.cameras:
            raise ValueError("at least one camera is required")
        if self.views not in VIEW_MODES:
            raise ValueError(f"views must be one of {list(VIEW_MODES)}, got {self.views!r}")
        overlap = sorted(set(self.evaluation_seeds()) & set(self.demo_seed_range()))
        if overlap:
            raise ValueError(f"demo_base_seed {self.demo_base_seed}: demo seeds {self.demo_seed_range().start}.."
                             f"{self.demo_seed_range().stop - 1} include evaluation seeds {overlap[:5]}")

    def evaluation_seeds(self, base_seeds: tuple[int, ...] | None = None) -> list[int]:
        """Every episode seed of the evaluations (`base + ep` for each base seed)."""
        return [int(s) + ep for s in (self.seeds if base_seeds is None else base_seeds) for ep in range(self.episodes)]

    def demo_seed_range(self) -> range:
        """The seeds `stp demos` may try by default (collect_demos' default max_attempts)."""
        return range(self.demo_base_seed, self.demo_base_seed + 3 * self.num_demos + 10)


@dataclass
class Observation:
    """One time step as the policy and the demo writer see it.

    images:  camera name -> (H, W, 3) uint8, the right way up.
    proprio: the suite's proprioception vector (float32; empty when the suite has none).
    state:   the full low-dimensional observation (float32), stored in demos.
    success: the task's success signal at this step.
    """

    images: dict[str, np.ndarray]
    proprio: np.ndarray
    state: np.ndarray
    success: bool = False


class TaskEnv(abc.ABC):
    """A seeded single-task environment that renders its cameras at every step."""

    task: str
    cameras: tuple[str, ...]
    image_size: int
    horizon: int
    action_low: np.ndarray
    action_high: np.ndarray
    fps: int = 30  # the control rate (actions per simulated second); demo datasets record it

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    @abc.abstractmethod
    def reset(self, seed: int) -> Observation:
        """Reset to the initial scene fixed by `seed` (the same seed always gives the same scene)."""

    @abc.abstractmethod
    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, dict[str, Any]]:
        """Apply one action; returns (observation, reward, done, info). `done` ends the episode early."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the renderer(s) explicitly (no EGL tracebacks at interpreter exit)."""

    def snapshot(self) -> Any:
        """The full simulator state, for planners that look ahead in the true simulator (`restore`)."""
        raise NotImplementedError(f"{type(self).__name__} has no snapshot/restore (needed by simulator-oracle planning)")

    def restore(self, snapshot: Any) -> Observation:
        """Return to a `snapshot()`; the next `step` continues exactly as from the saved state."""
        raise NotImplementedError(f"{type(self).__name__} has no snapshot/restore (needed by simulator-oracle planning)")

    def __enter__(self) -> "TaskEnv":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Expert(abc.ABC):
    """A demonstrator bound to one env; closed-loop on the simulator state."""

    @abc.abstractmethod
    def reset(self, seed: int) -> None:
        """Called after `env.reset(seed)`; seeds the expert's own noise."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> np.ndarray:
        """The action for the current step (may read the env's simulator state)."""


class Suite(abc.ABC):
    """One benchmark: its tasks, environments, experts and default protocol."""

    name: str
    # Tasks evaluated by default (the STP paper's five); any other task of the simulator by name.
    evaluation_tasks: tuple[str, ...]

    @abc.abstractmethod
    def available_tasks(self) -> tuple[str, ...]:
        """Every task name `make_env` accepts."""

    @abc.abstractmethod
    def make_env(
        self,
        task: str,
        cameras: tuple[str, ...] | None = None,
        image_size: int = 112,
        render: RenderConfig = RenderConfig(),
    ) -> TaskEnv:
        """A single-task env; seeds are given at `reset(seed)`."""

    @abc.abstractmethod
    def make_expert(self, env: TaskEnv, action_noise: float = 0.0) -> Expert:
        """The task's expert, bound to `env` (raises NotImplementedError where none exists)."""

    def protocol(self, profile: str = "cpu") -> SuiteProtocol:
        """The suite's evaluation protocol for a profile ('cpu' or 'gpu') from configs/suites/."""
        from stp.config import load_config

        return load_config(SuiteProtocol, f"suites/{self.name}/{profile}")


def _suite_modules() -> list[str]:
    """Every module of this package but base: each registers its suite when imported."""
    import pkgutil

    import eval.suites

    return [f"eval.suites.{m.name}" for m in pkgutil.iter_modules(eval.suites.__path__) if m.name != "base"]


# name -> Suite class. A suite is one file in eval/suites/ whose class carries `@register_suite(name)`,
# plus configs/suites/{name}/{cpu,gpu}.yaml; another package adds one on the `stp.suites` entry point.
SUITES = Registry("suite", group="stp.suites", modules=_suite_modules)
register_suite = SUITES.register


def get_suite(name: str) -> Suite:
    """An instance of the suite called `name` (its simulator is imported lazily)."""
    return SUITES.get(name)()
