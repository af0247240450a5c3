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


RENDER_VERSION = 2  # bump when a suite applies a RenderConfig field differently (recorded with demos and results)


@dataclass(frozen=True)
class RenderConfig:
    """Renderer settings, shared by demos and rollouts (the same values must be used for both).

    Each setting's cost and its effect on frames and on [CLS] embeddings is measured per suite by
    benchmarks/render_settings.py (docs/evaluation.md, "Renderer settings").
    multisamples: offscreen MSAA samples (`vis.quality.offsamples`); -1 keeps the model's own
                  (MuJoCo's default 4, the kitchen's XML 8).
    skybox:       draw the skybox (invisible from MetaWorld's and DMControl's cameras: same pixels).
    textures:     draw material textures (off: flat material colours).
    mesh_detail:  fraction of each large mesh's faces kept, by quadric decimation (fast-simplification),
                  in a render-only copy of the model; physics keeps the full meshes. 1.0: no change.
    """

    shadows: bool = False
    reflections: bool = False
    multisamples: int = -1
    skybox: bool = True
    textures: bool = True
    mesh_detail: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.mesh_detail <= 1.0:
            raise ValueError(f"render.mesh_detail must be in (0, 1], got {self.mesh_detail}")
        if self.multisamples < -1:
            raise ValueError(f"render.multisamples must be -1 (the model's own) or >= 0, got {self.multisamples}")

    @property
    def version(self) -> str:
        """e.g. 'render-v2 shadows=0 reflections=0 msaa=model skybox=1 textures=1 mesh=1': recorded with results."""
        msaa = "model" if self.multisamples < 0 else str(self.multisamples)
        return (f"render-v{RENDER_VERSION} shadows={int(self.shadows)} reflections={int(self.reflections)} msaa={msaa} "
                f"skybox={int(self.skybox)} textures={int(self.textures)} mesh={self.mesh_detail:g}")


MIN_DECIMATED_FACES = 2000  # meshes with fewer faces are drawn as they are


def make_renderer(model: Any, image_size: int, render: RenderConfig) -> Any:
    """A `mujoco.Renderer` of `model` with `render` applied; `update_scene` takes the physics' own data.

    Textures off and decimated meshes go into a render-only copy of the model (same bodies and geoms,
    so the physics' MjData drives it); MSAA is set before the GL context is made."""
    import copy

    import mujoco

    draw = model
    if not render.textures or render.mesh_detail < 1.0:
        draw = copy.copy(model)
        if not render.textures:
            draw.mat_texid[:] = -1
        if render.mesh_detail < 1.0:
            _decimate_meshes(draw, render.mesh_detail)
    saved = model.vis.quality.offsamples
    if render.multisamples >= 0:
        draw.vis.quality.offsamples = render.multisamples
    renderer = mujoco.Renderer(draw, image_size, image_size)
    if draw is model:
        model.vis.quality.offsamples = saved  # only the GL context needed it
    flags = renderer.scene.flags
    flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(render.shadows)
    flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(render.reflections)
    flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = bool(render.skybox)
    return renderer


def _decimate_meshes(model: Any, detail: float) -> None:
    """Replace every untextured mesh of more than MIN_DECIMATED_FACES faces by its quadric decimation
    (in place, within the mesh's own slots), with area-weighted vertex normals. Cached on disk."""
    for mesh in range(model.nmesh):
        faces = int(model.mesh_facenum[mesh])
        if faces <= MIN_DECIMATED_FACES or model.mesh_texcoordnum[mesh] > 0:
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


def _decimated(vertices: np.ndarray, triangles: np.ndarray, detail: float) -> tuple[np.ndarray, np.ndarray]:
    """fast-simplification of one mesh, cached under $STP_CACHE_DIR/render by a hash of the input."""
    import hashlib
    import os
    from pathlib import Path

    from stp.io import atomic_write

    key = hashlib.sha256(vertices.tobytes() + triangles.tobytes() + f"{detail!r}".encode()).hexdigest()[:24]
    path = Path(os.environ.get("STP_CACHE_DIR", Path.home() / ".cache" / "stp")) / "render" / f"mesh-{key}.npz"
    if path.exists():
        with np.load(path) as cached:
            return cached["vertices"], cached["triangles"]
    import fast_simplification

    vertices, triangles = fast_simplification.simplify(vertices, triangles, target_reduction=1.0 - detail)
    vertices, triangles = np.asarray(vertices, np.float64), np.asarray(triangles, np.int64)
    with atomic_write(path) as tmp:
        np.savez(tmp, vertices=vertices, triangles=triangles)
    return vertices, triangles


@dataclass
class SuiteProtocol:
    """A suite's evaluation protocol (loaded from configs/suites/{suite}/{profile}.yaml).

    `seeds` are base seeds: episode `ep` of base seed `s` uses seed `s + ep`.
    `metric` is "success" (success at the last step, the reference metric) or
    "score" (episode return / 10, DMControl).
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
    # BC training (STP paper Table 6).
    bc_epochs: int = 100
    bc_batch_size: int = 256
    bc_lr: float = 1e-3
    bc_eval_every: int = 5
    bc_policy: str = "mlp3_relu"
    finetune_batch_size: int = 64
    finetune_lr: float = 5e-5
    # Post-pre-training (STP paper Table 5).
    post_pretrain_epochs: int = 50
    post_pretrain_warmup_epochs: int = 5
    post_pretrain_batch_size: int = 1024
    post_pretrain_frame_interval: int = 4

    def validate(self) -> None:
        if self.metric not in ("success", "score"):
            raise ValueError(f"metric must be 'success' or 'score', got {self.metric!r}")
        if self.history_window < 1 or self.episodes < 1 or self.horizon < 1:
            raise ValueError("history_window, episodes and horizon must be >= 1")
        if not self.cameras:
            raise ValueError("at least one camera is required")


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


_REGISTRY: dict[str, str] = {
    "metaworld": "eval.suites.metaworld:MetaWorldSuite",
    "dmcontrol": "eval.suites.dmcontrol:DMControlSuite",
    "kitchen": "eval.suites.kitchen:KitchenSuite",
}


def get_suite(name: str) -> Suite:
    """The suite called `name` (imports its simulator lazily)."""
    import importlib

    if name not in _REGISTRY:
        raise KeyError(f"unknown suite {name!r}; expected one of {sorted(_REGISTRY)}")
    module_name, class_name = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)()
