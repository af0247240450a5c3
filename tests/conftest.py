"""Test-wide settings: headless rendering, offline hubs, one torch thread, a private cache.

One intra-op thread: the tests run env worker processes and loader workers beside the main process
on 2 cores, where more OpenMP threads spin for the cores and make small calls many times slower."""

import os

from stp.env import setup_environment

setup_environment()  # what the `stp` command does first (before mujoco or lerobot load)

import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import av  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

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


def stp(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """The real command line, in a fresh interpreter (`from conftest import stp`)."""
    return subprocess.run([sys.executable, "-m", "stp.cli", *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=300)


def cli(*args: str) -> subprocess.CompletedProcess:
    """The command line in this process (stp.cli.main: no interpreter start-up), with its exit status and output."""
    import contextlib
    import io
    import logging

    from stp.cli import main

    out, err = io.StringIO(), io.StringIO()
    handlers = [h for h in logging.getLogger().handlers if type(h) is logging.StreamHandler]  # earlier calls' log lines
    streams = [h.setStream(err) for h in handlers]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exit:  # argparse
            code = exit.code if isinstance(exit.code, int) else 2
        finally:
            for handler, stream in zip(handlers, streams):
                handler.setStream(stream)
    return subprocess.CompletedProcess(["stp", *map(str, args)], code, out.getvalue(), err.getvalue())


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    """Exit status 2 and, as the last stderr line, one `error:` line holding every fragment; no traceback."""
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]  # log lines may come first
    errors = [line for line in lines if line.startswith("error: ")]
    assert errors == lines[-1:] and "Traceback" not in result.stderr, result.stderr
    for fragment in fragments:
        assert fragment in errors[0], (fragment, errors[0])


TOY_VIDEO_SIZE = 48


def write_toy_video(path: Path, num_frames: int = 40, offset: int = 0) -> None:
    """A bright square moving right at one pixel per frame over a dark gradient: learnable and predictable."""
    size = TOY_VIDEO_SIZE
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=30)
        stream.width = stream.height = size
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "10"}
        y, x = np.mgrid[0:size, 0:size]
        for t in range(num_frames):
            image = np.zeros((size, size, 3), np.uint8)
            image[..., 2] = (x + y).astype(np.uint8) * 2
            left = (t + offset) % (size - 12)
            image[16:28, left : left + 12] = (240, 200, 40)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


@pytest.fixture(scope="session")
def video_folder(tmp_path_factory) -> Path:
    """Three toy videos (40 frames, 48 px) of the moving square."""
    folder = tmp_path_factory.mktemp("videos")
    for k in range(3):
        write_toy_video(folder / f"clip{k}.mp4", offset=7 * k)
    return folder


# The three longest tests (minutes each), in the order they start.
LONGEST = ("test_every_readme_command_runs", "test_gpu_profile_runs_every_stage", "test_benchmark_smoke_end_to_end")


def pytest_collection_modifyitems(config, items):
    """The longest tests first, then the other `slow` ones, then the rest (a stable sort: file order within each),
    so that under pytest-xdist (`make test` runs two workers, handing out a test or two at a time) the long ones
    start early and the workers finish together on the short ones."""
    def rank(item) -> tuple[int, int]:
        name = item.originalname or item.name
        return (0, LONGEST.index(name)) if name in LONGEST else (1 if item.get_closest_marker("slow") else 2, 0)

    items.sort(key=rank)
