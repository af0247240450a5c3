"""The Suite interface every benchmark implements once (MetaWorld, DMControl, Franka Kitchen).

A suite knows its tasks, builds seeded single-task environments that render camera images,
provides an expert for demonstrations where one exists, and states its evaluation protocol.
Everything downstream (demos, embedding cache, BC, rollouts, reports) talks only to this
interface, so no suite-specific branch appears in the shared loops.
"""

from __future__ import annotations

import abc
import functools
from dataclasses import dataclass, field, fields
from typing import Any, Callable

import numpy as np

from stp.errors import ConfigError, did_you_mean
from stp.registry import Registry


RENDER_VERSION = 2  # bump when a suite applies a RenderConfig field differently (recorded with demos and results)
# Demo seeds start here: above every protocol's evaluation seeds (100-324 MetaWorld / DMControl, 123-174
# kitchen), the default corpus' (10_000 + attempts) and MaskViT's videos (1000 + episodes).
DEMO_BASE_SEED = 100_000
VIEW_MODES = ("per_view", "concat")
SCORES = ("return/10", "expert")  # SuiteProtocol.score


def max_demo_attempts(num_episodes: int) -> int:
    """Episode seeds `stp demos` tries by default to keep `num_episodes` (failed expert episodes are skipped):
    the one rule behind collect_demos' default and the benchmark's seed-disjointness check."""
    return 3 * int(num_episodes) + 10


@dataclass(frozen=True)
class RenderConfig:
    """Renderer settings, shared by demos and rollouts (the same values must be used for both).

    Each setting's cost and its effect on frames and on [CLS] embeddings is measured per suite by
    benchmarks/render_settings.py (docs/evaluation.md, "Renderer settings"); a field left None takes
    the suite's measured choice (SUITE_RENDER), resolved by `resolve(suite)` when an env is made.
    multisamples: offscreen MSAA samples (`vis.quality.offsamples`); -1 keeps the model's own
                  (MuJoCo's default 4, the kitchen's XML 8; Mesa llvmpipe draws any count > 0 as 4).
    skybox:       draw the skybox (invisible from MetaWorld's and DMControl's cameras: same pixels).
    textures:     draw material textures (off: flat material colours).
    mesh_detail:  fraction of the faces kept in each large render-only mesh, by quadric decimation
                  (fast-simplification); physics keeps the full meshes. 1.0: no change.
    """

    shadows: bool = False
    reflections: bool = False
    multisamples: int | None = None
    skybox: bool | None = None
    textures: bool = True
    mesh_detail: float | None = None

    def __post_init__(self) -> None:
        if self.mesh_detail is not None and not 0.0 < self.mesh_detail <= 1.0:
            raise ValueError(f"render.mesh_detail must be in (0, 1], got {self.mesh_detail}")
        if self.multisamples is not None and self.multisamples < -1:
            raise ValueError(f"render.multisamples must be -1 (the model's own) or >= 0, got {self.multisamples}")

    def resolve(self, suite: str) -> "RenderConfig":
        """Every None field replaced by the suite's choice (SUITE_RENDER)."""
        chosen = SUITE_RENDER.get(suite, BASELINE_RENDER)
        return RenderConfig(**{f.name: getattr(chosen, f.name) if getattr(self, f.name) is None else getattr(self, f.name)
                               for f in fields(self)})

    def version(self, suite: str) -> str:
        """e.g. 'render-v2 shadows=0 reflections=0 msaa=0 skybox=0 textures=1 mesh=0.1': recorded with results."""
        r = self.resolve(suite)
        msaa = "model" if r.multisamples < 0 else str(r.multisamples)
        return (f"render-v{RENDER_VERSION} shadows={int(r.shadows)} reflections={int(r.reflections)} msaa={msaa} "
                f"skybox={int(r.skybox)} textures={int(r.textures)} mesh={r.mesh_detail:g}")


# render-v1: shadows and reflections off, everything else the model's own (the baseline of the measurements).
BASELINE_RENDER = RenderConfig(multisamples=-1, skybox=True, textures=True, mesh_detail=1.0)
# The measured choice per suite (docs/evaluation.md, "Renderer settings"): a setting is taken where its
# embedding change (1 - cos) stays under 10% of what 5 control steps change, and it saves time.
SUITE_RENDER = {
    "metaworld": RenderConfig(multisamples=0, skybox=False, textures=True, mesh_detail=0.1),
    "dmcontrol": RenderConfig(multisamples=0, skybox=False, textures=True, mesh_detail=1.0),
    "kitchen": RenderConfig(multisamples=-1, skybox=True, textures=True, mesh_detail=0.25),
}


MIN_DECIMATED_FACES = 2000  # meshes with fewer faces are drawn as they are


def make_renderer(model: Any, image_size: int, render: RenderConfig, suite: str) -> Any:
    """A `mujoco.Renderer` of `model` with `render` (resolved for `suite`) applied.

    Textures off and decimated meshes change the model in place, but only what physics never reads:
    material texture ids, and meshes that no colliding geom uses (inertias were computed at compile
    time). A copy of the model would go stale: tasks change geom sizes and colours at reset."""
    import mujoco

    render = render.resolve(suite)
    if not render.textures:
        model.mat_texid[:] = -1
    if render.mesh_detail < 1.0:
        _decimate_meshes(model, render.mesh_detail)
    # The GL context's offscreen buffer: the frame's size (the kitchen's XML asks 2560x1920 at 8x MSAA,
    # ~0.5 GB per env; the pixels are the same) and the MSAA setting; the model keeps its own values.
    quality, size = model.vis.quality, model.vis.global_
    saved = quality.offsamples, size.offwidth, size.offheight
    if render.multisamples >= 0:
        quality.offsamples = render.multisamples
    size.offwidth = size.offheight = image_size
    renderer = mujoco.Renderer(model, image_size, image_size)
    quality.offsamples, size.offwidth, size.offheight = saved
    flags = renderer.scene.flags
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(render.shadows)
    flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(render.reflections)
    flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = bool(render.skybox)
    return renderer


def _decimate_meshes(model: Any, detail: float) -> None:
    """Replace every render-only (no colliding geom uses it), untextured mesh of more than
    MIN_DECIMATED_FACES faces by its quadric decimation, in its own slots, with area-weighted vertex
    normals."""
    import mujoco

    colliding = {int(model.geom_dataid[g]) for g in range(model.ngeom)
                 if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and (model.geom_contype[g] or model.geom_conaffinity[g])}
    for mesh in range(model.nmesh):
        faces = int(model.mesh_facenum[mesh])
        if faces <= MIN_DECIMATED_FACES or model.mesh_texcoordnum[mesh] > 0 or mesh in colliding:
            continue
        v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        f0, n0 = int(model.mesh_faceadr[mesh]), int(model.mesh_normaladr[mesh])
        vertices = model.mesh_vert[v0 : v0 + nv].astype(np.float64)
        triangles = model.mesh_face[f0 : f0 + faces].astype(np.int64)
        vertices, triangles = _decimated(vertices, triangles, detail)
        if len(vertices) > min(nv, int(model.mesh_normalnum[mesh])) or len(triangles) > faces:
            continue  # cannot happen for a reduction; keep the original rather than overflow its slots
        normals = np.zeros_like(vertices)
        corners = vertices[triangles]
        face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        for k in range(3):
            np.add.at(normals, triangles[:, k], face_normals)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        model.mesh_vert[v0 : v0 + len(vertices)] = vertices
        model.mesh_vertnum[mesh] = len(vertices)
        model.mesh_normal[n0 : n0 + len(vertices)] = normals
        model.mesh_normalnum[mesh] = len(vertices)
        model.mesh_face[f0 : f0 + len(triangles)] = triangles
        model.mesh_facenormal[f0 : f0 + len(triangles)] = triangles
        model.mesh_facenum[mesh] = len(triangles)


@functools.lru_cache(maxsize=64)
def _decimated_bytes(vertices: bytes, triangles: bytes, detail: float) -> tuple[np.ndarray, np.ndarray]:
    import fast_simplification

    points = np.frombuffer(vertices, np.float64).reshape(-1, 3).copy()  # writable, as the binding needs
    faces = np.frombuffer(triangles, np.int64).reshape(-1, 3).copy()
    points, faces = fast_simplification.simplify(points, faces, target_reduction=1.0 - detail)
    return np.asarray(points, np.float64), np.asarray(faces, np.int64)


def _decimated(vertices: np.ndarray, triangles: np.ndarray, detail: float) -> tuple[np.ndarray, np.ndarray]:
    """fast-simplification of one mesh (deterministic), memoised per process: the envs of a worker
    decimate each mesh once (MetaWorld ~0.6 s, the kitchen ~1.4 s on the loaded 2-core sandbox)."""
    return _decimated_bytes(vertices.tobytes(), triangles.tobytes(), float(detail))


@dataclass
class SuiteProtocol:
    """A suite's evaluation protocol (loaded from configs/suites/{suite}/{profile}.yaml).

    `seeds` are base seeds: episode `ep` of base seed `s` uses seed `s + ep`.
    `metric` is "success" (success at the last step, the reference metric) or
    "score" (`normalised_score` of the episode return, e.g. DMControl's return / 10).
    `image_size` is the render size of demos and rollouts; `encoder_image_size` the input size that
    every encoder of a comparison is loaded at (checkpoints' position embeddings resampled, random
    inits built at it), so all see the same pixels and the same number of tokens.
    `demo_base_seed`: demos use seeds demo_base_seed, +1, ... (failures skipped), far from every
    evaluation seed; `stp bc` refuses demos whose episode seeds are evaluation seeds.
    `views`: "per_view" trains one policy per camera and reports the mean over the views (R3M's
    kitchen protocol); "concat" concatenates the views' features into one policy.
    `bc_small_init`: the policy's "make weights small" rule (eval/policy.py); "" = its reference's.
    `score` (metric "score"): "return/10" (the paper's DMControl score at 1000 steps) or "expert":
    100 x return / `expert_returns[task]`, the expert's mean return over this protocol's horizon
    (measured, docs/evaluation.md "Calibration"), so a score is a percentage of the expert at any horizon.
    `demo_min_fraction`: keep only demos whose return reaches this fraction of `expert_returns[task]`
    (0: the suite's success signal decides). `demo_expert`: the suite's expert option for demos ("" = its default;
    DMControl: "planner", "mlp" (the distilled expert of eval/experts/distill.py) or "scripted").
    `demo_action_noise` / `demo_noise_free_labels`: the demos' default action noise (std) and whether their label is
    the expert's action before it (DART); `stp demos` options override them.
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
    score: str = "return/10"
    expert_returns: dict[str, float] = field(default_factory=dict)
    demo_min_fraction: float = 0.0
    demo_expert: str = ""
    demo_action_noise: float = 0.0
    demo_noise_free_labels: bool = False

    def validate(self) -> None:
        if self.metric not in ("success", "score"):
            raise ValueError(f"metric must be 'success' or 'score', got {self.metric!r}")
        if self.score not in SCORES:
            raise ValueError(f"score must be one of {list(SCORES)}, got {self.score!r}")
        if self.demo_action_noise < 0:
            raise ValueError(f"demo_action_noise must be >= 0, got {self.demo_action_noise}")
        if not 0.0 <= self.demo_min_fraction <= 1.0:
            raise ValueError(f"demo_min_fraction must be in [0, 1], got {self.demo_min_fraction}")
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

    def expert_return(self, task: str) -> float:
        """The expert's return on `task` over this horizon (`expert_returns`), or a ConfigError naming what is missing."""
        from stp.errors import ConfigError

        if task not in self.expert_returns:
            raise ConfigError(f"{self.suite}: no expert_returns entry for task {task!r} (the protocol has "
                              f"{sorted(self.expert_returns) or 'none'}); score=expert and demo_min_fraction need the "
                              f"expert's return over the horizon {self.horizon}")
        return float(self.expert_returns[task])

    def normalised_score(self, task: str, episode_return: float) -> float:
        """The record's `score` of a return: return / 10, or 100 x return / the expert's return (`score`)."""
        if self.score == "expert":
            return 100.0 * float(episode_return) / self.expert_return(task)
        return float(episode_return) / 10.0

    def evaluation_seeds(self, base_seeds: tuple[int, ...] | None = None) -> list[int]:
        """Every episode seed of the evaluations (`base + ep` for each base seed)."""
        return [int(s) + ep for s in (self.seeds if base_seeds is None else base_seeds) for ep in range(self.episodes)]

    def demo_seed_range(self) -> range:
        """The seeds `stp demos` may try by default (collect_demos' default max_attempts)."""
        return range(self.demo_base_seed, self.demo_base_seed + max_demo_attempts(self.num_demos))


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

    # The last `act`'s action before its `action_noise` (clipped like it): what demos record as the label with
    # noise_free_labels (DART, Laskey et al. 2017: execute the noisy action, imitate the expert's); an expert that
    # never sets it cannot record such demos (rollout_expert says so).
    label: np.ndarray | None = None

    @abc.abstractmethod
    def reset(self, seed: int) -> None:
        """Called after `env.reset(seed)`; seeds the expert's own noise."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> np.ndarray:
        """The action for the current step (may read the env's simulator state)."""


class StateFeedbackExpert(Expert):
    """An expert that is a function of `Observation.state` alone (no hidden plan), plus Gaussian `action_noise`
    seeded by `reset`, clipped to [-1, 1]: DMControl's scripted and distilled experts."""

    def __init__(self, policy: Callable[[np.ndarray], np.ndarray], action_noise: float = 0.0):
        self.policy = policy
        self.action_noise = float(action_noise)
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed + 1_000_003)

    def act(self, observation: Observation) -> np.ndarray:
        action = np.asarray(self.policy(observation.state), dtype=np.float64)
        self.label = np.clip(action, -1.0, 1.0).astype(np.float32)
        if self.action_noise:
            action = action + self.action_noise * self.rng.standard_normal(action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


class Suite(abc.ABC):
    """One benchmark: its tasks, environments, experts and default protocol."""

    name: str
    # Tasks evaluated by default (the STP paper's five); any other task of the simulator by name.
    evaluation_tasks: tuple[str, ...]

    @abc.abstractmethod
    def available_tasks(self) -> tuple[str, ...]:
        """Every task name `make_env` accepts."""

    def held_out_tasks(self) -> set[str]:
        """The evaluation tasks and the tasks that share their objects: what a pre-training corpus leaves out."""
        return set(self.evaluation_tasks)

    def check_tasks(self, tasks: Any) -> None:
        """A ConfigError naming each unknown task and the closest known name, before any work starts."""
        known = self.available_tasks()
        unknown = [t for t in ([tasks] if isinstance(tasks, str) else tasks) if t not in known]
        if unknown:
            named = ", ".join(f"{t!r}{did_you_mean(t, known)}" for t in unknown)
            raise ConfigError(f"unknown {self.name} task(s) {named}; expected some of {', '.join(sorted(known))}")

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
    def make_expert(self, env: TaskEnv, action_noise: float = 0.0, **options: Any) -> Expert:
        """The task's expert, bound to `env` (raises NotImplementedError where none exists); `options` are
        suite-specific (`collect_demos(expert_options=...)` passes them, e.g. DMControl's `replay_from`)."""

    def protocol_source(self, profile: str = "cpu") -> str:
        """Where the protocol of a profile is: configs/suites/{name}/{profile}.yaml; a suite of another package
        returns the path of its own YAML."""
        return f"suites/{self.name}/{profile}"

    def protocol(self, profile: str = "cpu") -> SuiteProtocol:
        """The suite's evaluation protocol for a profile ('cpu' or 'gpu'), from `protocol_source(profile)`."""
        from stp.config import load_config

        return load_config(SuiteProtocol, self.protocol_source(profile))


def _suite_modules() -> list[str]:
    """Every module of this package but base: each registers its suite when imported."""
    import pkgutil

    import eval.suites

    return [f"eval.suites.{m.name}" for m in pkgutil.iter_modules(eval.suites.__path__) if m.name != "base" and not m.ispkg]


# name -> Suite class. A suite is one file in eval/suites/ whose class carries `@register_suite(name)`,
# plus configs/suites/{name}/{cpu,gpu}.yaml; another package adds one on the `stp.suites` entry point.
SUITES = Registry("suite", group="stp.suites", modules=_suite_modules)
register_suite = SUITES.register


def get_suite(name: str) -> Suite:
    """An instance of the suite called `name` (its simulator is imported lazily, after `setup_environment`:
    MUJOCO_GL must be set before mujoco loads)."""
    from stp.env import setup_environment

    setup_environment()
    return SUITES.get(name)()
