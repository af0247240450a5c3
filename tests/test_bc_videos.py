"""`stp bc videos: k`: the first k episodes of the final evaluation as MP4s and a PNG grid per (encoder, task),
linked from `stp report`."""

import json

import av
import numpy as np
import pytest
from PIL import Image

from stp.cli import main
from test_features import shared_demos


@pytest.mark.slow
def test_stp_bc_saves_rollout_videos_and_grid(tmp_path_factory, tmp_path, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    demos = shared_demos(tmp_path_factory)
    out = tmp_path / "run"
    args = ["bc", "--encoder", "random:vit_tiny_patch16:64", "--name", "random tiny", "--demos", str(demos), "--task", "drawer-open",
            "--out", str(out), "--seed", "100", "--seed", "200", "--set", "episodes=3", "--set", "horizon=12", "--set", "bc_epochs=2",
            "--set", "bc_eval_every=1", "--set", "image_size=64", "--set", "num_demos=2", "--workers", "0", "--videos", "2",
            f"cache_dir={tmp_path / 'cache'}", "--no-progress"]
    assert main(args) == 0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    final = [r for r in records if r["final"] and r["seed"] == 100][0]
    folder = out / "videos" / "random_tiny" / "drawer-open"  # the first seed's final evaluation only
    assert sorted(p.name for p in folder.iterdir()) == ["grid.png", "seed100.mp4", "seed101.mp4"]
    for seed in [e["seed"] for e in final["episode_results"][:2]]:
        with av.open(str(folder / f"seed{seed}.mp4")) as container:
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
        assert len(frames) == 12 + 1 and frames[0].shape[1] == 64  # reset + every step; one 64 px camera
        assert frames[0].shape[0] > 64  # the header line with seed, success and return
    grid = np.asarray(Image.open(folder / "grid.png"))
    assert grid.shape[0] > 2 * 64 and grid.shape[1] == 6 * 64  # one row per recorded episode, 6 steps each
    assert not (out / "videos" / "random_tiny" / "drawer-open" / "seed200.mp4").exists()
    # `stp report` links the grid and the clips, relative to its own folder.
    from eval.report import write_report

    text = write_report([out], out / "report")
    assert "## Rollout videos" in text
    assert "- random_tiny, drawer-open: ![grid](../videos/random_tiny/drawer-open/grid.png)" in text
    assert "[seed100](../videos/random_tiny/drawer-open/seed100.mp4)" in text
