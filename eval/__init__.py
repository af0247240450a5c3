"""Evaluation: suites, experts, demonstrations, frozen embeddings, BC policies, rollouts, reports."""

import os

import stp  # noqa: F401  (offline hubs, quiet dataset progress bars)

# Headless rendering (Mesa EGL on CPUs, the NVIDIA driver on GPUs); must be set before mujoco loads.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
os.environ.setdefault("HF_HUB_OFFLINE", "1")
