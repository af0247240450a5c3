"""Test-wide settings: headless rendering, offline hubs, one torch thread, a private cache.

One intra-op thread: the tests run env worker processes and loader workers beside the main process
on 2 cores, where more OpenMP threads spin for the cores and make small calls many times slower."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """STP_CACHE (embeddings, video indices, the default corpus) in a session tmp folder, never ~/.cache/stp;
    child processes (the CLI, workers) inherit it."""
    root = tmp_path_factory.mktemp("stp_cache")
    previous = {key: os.environ.pop(key, None) for key in ("STP_CACHE", "STP_CACHE_DIR")}
    os.environ["STP_CACHE"] = str(root)
    yield root
    os.environ.pop("STP_CACHE", None)
    os.environ.update({key: value for key, value in previous.items() if value is not None})
