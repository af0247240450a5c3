"""docs/ARCHITECTURE.md's worked examples, run: a package outside the repository adds an objective, a suite, an
encoder format and a command the documented way (entry points in its metadata, here a dist-info folder on
PYTHONPATH, which is what `pip install` writes), and each is run end to end through the real `stp` commands
at tiny size: pre-training the toy objective (its post-optimiser-step hook counted), demos of the toy suite,
BC of an encoder of the toy format on them, and the report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from conftest import write_toy_video

ROOT = Path(__file__).resolve().parents[1]

PACKAGE = '''
"""A toy extension of the STP toolkit (tests/test_worked_examples.py)."""

import numpy as np
import torch
import torch.nn.functional as F

from eval.suites.base import Expert, Observation, Suite, TaskEnv
from stp.formats import EncoderFormat
from stp.formats.random_init import random_encoder
from stp.models import Objective
from stp.models.vit import VisionTransformer


class ToyViT(VisionTransformer):
    """Predicts each frame's mean colour from its [CLS] token; counts its optimiser steps (an EMA would go here)."""

    objective = "toy"

    def __init__(self, img_size=224, patch_size=16, in_chans=3, embed_dim=192, depth=12, num_heads=3, mlp_ratio=4.0):
        super().__init__(img_size, patch_size, in_chans, embed_dim, depth, num_heads, mlp_ratio)
        self.head = torch.nn.Linear(self.embed_dim, 3)
        self.register_buffer("steps_seen", torch.zeros((), dtype=torch.int64))

    def forward(self, batch):
        frames = batch["frames"][:, 0]
        loss = F.mse_loss(self.head(self.forward_encoder(frames)[0][:, 0]), frames.mean(dim=(2, 3)))
        return {"loss": loss}

    def after_optimizer_step(self, step):
        self.steps_seen.fill_(step)


OBJECTIVE = Objective("toy", ToyViT)


def load(path, image_size=32, **options):
    encoder = random_encoder("vit_tiny_patch16", image_size)
    encoder.name = "toy-encoder"
    return encoder


FORMAT = EncoderFormat("toyfmt", detect=lambda path: path.suffix == ".toy", load=load, description="a toy encoder")


class PointEnv(TaskEnv):
    """A point on a line moving to a seeded target; one camera sees it as a bright column."""

    horizon, fps = 8, 10

    def __init__(self, task, cameras=None, image_size=32):
        self.task, self.cameras, self.image_size = task, tuple(cameras or ("top",)), image_size
        self.action_low, self.action_high = -np.ones(1, np.float32), np.ones(1, np.float32)

    def observe(self):
        image = np.zeros((self.image_size, self.image_size, 3), np.uint8)
        image[:, int(self.x * (self.image_size - 1))] = 255
        image[0, int(self.target * (self.image_size - 1)), 0] = 200
        state = np.array([self.x, self.target], np.float32)
        return Observation({c: image for c in self.cameras}, np.array([self.x], np.float32), state,
                           abs(self.x - self.target) < 0.05)

    def reset(self, seed):
        rng = np.random.default_rng(seed)
        self.x, self.target = float(rng.uniform(0, 1)), float(rng.uniform(0, 1))
        return self.observe()

    def step(self, action):
        self.x = float(np.clip(self.x + 0.2 * float(action[0]), 0, 1))
        observation = self.observe()
        return observation, -abs(self.x - self.target), False, {}

    def close(self):
        pass


class Toward(Expert):
    def __init__(self, env):
        self.env = env

    def reset(self, seed):
        pass

    def act(self, observation):
        return np.clip([(self.env.target - self.env.x) * 5], -1, 1).astype(np.float32)


class ToySuite(Suite):
    name = "toy"
    evaluation_tasks = ("reach",)

    def available_tasks(self):
        return ("reach",)

    def make_env(self, task, cameras=None, image_size=32, render=None):
        return PointEnv(task, cameras, image_size)

    def make_expert(self, env, action_noise=0.0, **options):
        return Toward(env)

    def protocol_source(self, profile="cpu"):
        from pathlib import Path

        return str(Path(__file__).with_name(f"protocol_{profile}.yaml"))


def register(parser):
    """Say hello (a command of another package)."""
    parser.set_defaults(func=lambda args: print("hello from toyext") or 0)
'''

PROTOCOL = '''
suite: toy
tasks: [reach]
cameras: [top]
image_size: 32
encoder_image_size: 32
history_window: 1
use_proprio: true
seeds: [100]
episodes: 2
horizon: 8
metric: success
num_demos: 2
demo_base_seed: 5000
bc_epochs: 2
bc_eval_every: 1
bc_batch_size: 8
'''

ENTRY_POINTS = '''
[stp.objectives]
toy = toyext:OBJECTIVE

[stp.encoder_formats]
toyfmt = toyext:FORMAT

[stp.suites]
toy = toyext:ToySuite

[stp.commands]
toy-hello = toyext:register
'''


@pytest.fixture(scope="module")
def toyext(tmp_path_factory) -> dict[str, str]:
    """The toy package and its installed metadata (entry points) in a folder; the environment to run it with."""
    site = tmp_path_factory.mktemp("site")
    (site / "toyext").mkdir()
    (site / "toyext" / "__init__.py").write_text(textwrap.dedent(PACKAGE))
    (site / "toyext" / "protocol_cpu.yaml").write_text(textwrap.dedent(PROTOCOL))
    info = site / "toyext-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toyext\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(ENTRY_POINTS))
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}


def stp(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, "-m", "stp.cli", *map(str, args)], cwd=ROOT, env=env, capture_output=True,
                            text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    return result


def test_another_packages_command_appears(toyext):
    assert "toy-hello" in stp(toyext, "--help").stdout
    assert stp(toyext, "toy-hello").stdout.strip() == "hello from toyext"


@pytest.mark.slow
def test_a_toy_objective_pretrains_and_its_post_step_hook_runs(toyext, tmp_path):
    videos = tmp_path / "videos"
    videos.mkdir()
    write_toy_video(videos / "clip.mp4", num_frames=12)
    run = tmp_path / "run"
    stp(toyext, "pretrain", "--config", "pretrain/cpu_stp", "--data", videos, "--run-dir", run, "model.name=toy_vit_tiny_patch16",
        "model.kwargs={depth: 1}", "data.image_size=32", "data.num_frames=1", "data.num_workers=0", "data.frames_per_sample=4",
        "batch_size=2", "max_steps=3", "amp=none", "progress=false", f"data.cache_dir={tmp_path / 'index'}")
    config = json.loads((run / "checkpoints" / "step_00000003" / "config.json").read_text())
    assert config["objective"] == "toy"
    from stp.checkpoint import read_checkpoint

    state = read_checkpoint(run / "checkpoints" / "step_00000003")[0]
    assert int(state["steps_seen"]) == 3  # after_optimizer_step ran after each of the 3 optimiser steps


@pytest.mark.slow
def test_a_toy_suite_and_format_run_demos_bc_and_the_report(toyext, tmp_path):
    stp(toyext, "demos", "--suite", "toy", "--root", tmp_path / "demos", "--episodes", 2, "--keep-failed")
    (tmp_path / "weights.toy").write_bytes(b"toy")
    stp(toyext, "bc", "--suite", "toy", "--encoder", tmp_path / "weights.toy", "--demos", tmp_path / "demos",
        "--out", tmp_path / "bc", "--workers", 0, "--no-progress", f"cache_dir={tmp_path / 'cache'}")
    records = [json.loads(line) for line in (tmp_path / "bc" / "results.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in records] == [1, 2] and records[-1]["suite"] == "toy"
    assert records[-1]["encoder"]["name"] == "toy-encoder" and [e["seed"] for e in records[-1]["episode_results"]] == [100, 101]
    report = stp(toyext, "report", tmp_path / "bc").stdout
    assert "| toy-encoder |" in report and "toy" in report
