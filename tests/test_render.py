"""Renderer settings (RenderConfig) on the real simulators: each takes effect, physics is untouched."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from eval.rollout import EnvSpec
from eval.suites.base import BASELINE_RENDER, SUITE_RENDER, RenderConfig, get_suite


def test_unset_fields_take_the_suites_choice_and_are_versioned():
    assert RenderConfig().resolve("metaworld") == SUITE_RENDER["metaworld"]
    assert RenderConfig(multisamples=4).resolve("dmcontrol").multisamples == 4
    assert RenderConfig().version("kitchen") != RenderConfig().version("metaworld")
    assert BASELINE_RENDER.version("kitchen") == BASELINE_RENDER.version("metaworld")
    assert "msaa=0" in EnvSpec("metaworld", "reach", ("top_cap2",), 64).render_version
    with pytest.raises(ValueError, match="mesh_detail"):
        RenderConfig(mesh_detail=0.0)


def frames(render, steps=3, camera="top_cap2"):
    """Frames of a seeded MetaWorld episode (fixed actions) under a render setting."""
    with get_suite("metaworld").make_env("drawer-open", cameras=(camera,), image_size=64, render=render) as env:
        out = [env.reset(100).images[camera]]
        for _ in range(steps):
            out.append(env.step(np.array([0.5, -0.5, 0.2, 1.0]))[0].images[camera])
    return np.stack(out)


def test_each_metaworld_setting_takes_effect():
    base = frames(BASELINE_RENDER)
    assert np.array_equal(frames(replace(BASELINE_RENDER, skybox=False)), base)  # no sky in top_cap2's view
    for change in ({"multisamples": 0}, {"textures": False}, {"mesh_detail": 0.1}):
        assert not np.array_equal(frames(replace(BASELINE_RENDER, **change)), base), change


def test_kitchen_meshes_are_decimated_for_rendering_only():
    """Render-only meshes lose faces, colliding ones keep theirs, and the physics is bit-identical."""
    from eval.suites.kitchen import KitchenTaskEnv

    runs = {}
    for detail in (1.0, 0.25):
        with KitchenTaskEnv("microwave", cameras=("left_cap",), image_size=32, render=replace(BASELINE_RENDER, mesh_detail=detail)) as env:
            m = env.model
            colliding = {int(m.geom_dataid[g]) for g in range(m.ngeom)
                         if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and (m.geom_contype[g] or m.geom_conaffinity[g])}
            faces = m.mesh_facenum.copy()
            env.reset(3)
            rng = np.random.default_rng(0)
            qpos = [env.step(rng.uniform(env.action_low, env.action_high))[0].state for _ in range(3)]
            runs[detail] = faces, np.stack(qpos)
    full, less = runs[1.0][0], runs[0.25][0]
    decimated = np.flatnonzero(less < full)
    assert len(decimated) >= 9 and not set(decimated) & colliding  # the arm's visual meshes
    assert less.sum() < 0.5 * full.sum()
    assert np.array_equal(runs[1.0][1], runs[0.25][1])


def test_decimation_is_the_same_in_another_process():
    """Demos and rollouts are rendered by different processes: they must draw the same meshes."""
    import subprocess
    import sys

    code = ("import hashlib, eval; from dataclasses import replace; from eval.suites.base import BASELINE_RENDER, get_suite; "
            "e = get_suite('metaworld').make_env('drawer-open', cameras=('top_cap2',), image_size=32, "
            "render=replace(BASELINE_RENDER, mesh_detail=0.1)); m = e._renderer.model; "
            "print(hashlib.sha256(m.mesh_vert.tobytes() + m.mesh_face.tobytes() + m.mesh_facenum.tobytes()).hexdigest()); e.close()")
    digests = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()[-1]
               for _ in range(2)}
    assert len(digests) == 1
