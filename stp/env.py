"""The process environment the toolkit runs in, set by one explicit call, never at import.

`setup_environment()` is called by the `stp` command first thing, by the two doors to the simulators
and datasets (`eval.suites.get_suite`, `stp.data.lerobot.open_dataset`) and by tests/conftest.py; a
script using the Python API calls it once before anything else. Values already in the environment win.
Child processes (rollout and demo workers) inherit it.
"""

from __future__ import annotations

import os
import warnings

DEFAULTS = {
    "MUJOCO_GL": "egl",  # headless rendering (Mesa EGL on CPUs, the NVIDIA driver on GPUs); read when mujoco loads
    "HF_HUB_OFFLINE": "1",  # nothing is ever fetched from a hub: datasets and weights are local files
    "HF_DATASETS_OFFLINE": "1",
    "HF_DATASETS_DISABLE_PROGRESS_BARS": "1",  # LeRobot datasets: no "Map" bars per episode
}


def setup_environment() -> None:
    """Headless rendering, offline hubs, quiet dataset progress bars (each unless already set)."""
    for key, value in DEFAULTS.items():
        os.environ.setdefault(key, value)
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    warnings.filterwarnings("ignore", message="Cannot enable progress bars", category=UserWarning)  # LeRobot re-enables them
