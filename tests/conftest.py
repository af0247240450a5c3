"""Test-wide settings: headless rendering, offline hubs, one torch thread.

One intra-op thread: the tests run env worker processes and loader workers beside the main process
on 2 cores, where more OpenMP threads spin for the cores and make small calls many times slower."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import torch  # noqa: E402

torch.set_num_threads(1)
