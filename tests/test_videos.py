"""Rollout videos from a real MetaWorld evaluation at tiny size."""

import av
import numpy as np
import torch
from PIL import Image

from eval.policy import make_policy
from eval.rollout import EnvPool, EnvSpec, PolicyAgent
from eval.videos import FAILURE, HEADER, SUCCESS, write_videos
from stp.formats.random_init import random_encoder


def test_videos_and_grid_of_recorded_episodes(tmp_path):
    spec = EnvSpec("metaworld", "drawer-open", ("top_cap2", "corner"), 32)
    torch.manual_seed(0)
    encoder = random_encoder("vit_tiny_patch16", 32)
    policy = make_policy("mlp3_relu", 2 * 3 * encoder.embed_dim + 4, 4)
    with EnvPool(spec, num_workers=0) as pool:
        results = pool.evaluate(PolicyAgent(encoder, policy, spec.cameras, 3, True), [100, 101, 102], 4, record_episodes=2)
    paths = write_videos(results, tmp_path, "random-tiny", "drawer-open", fps=5)
    assert [p.name for p in paths] == ["seed100.mp4", "seed101.mp4", "grid.png"]
    with av.open(str(paths[0])) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == 5 and frames[0].shape == (32 + HEADER, 64, 3)  # reset + 4 steps; two views side by side
    # The views are the recorded frames (up to H.264), the header is text on black.
    top = results[0].frames["top_cap2"][0].astype(float)
    assert np.abs(frames[0][HEADER:, :32].astype(float) - top).mean() < 12
    # White text on the header's colour: red for a failed episode (these 4-step episodes all fail), green for a success.
    assert not results[0].success and frames[0][:HEADER].max() > 200
    assert np.abs(np.median(frames[0][:HEADER].reshape(-1, 3), axis=0) - FAILURE).max() < 30  # up to H.264
    grid = np.asarray(Image.open(paths[2]))
    assert grid.shape == (2 * (32 + HEADER), 6 * 64, 3)  # 2 recorded episodes x 6 columns of both views
    assert tuple(np.median(grid[:HEADER].reshape(-1, 3), axis=0)) == FAILURE and SUCCESS != FAILURE
