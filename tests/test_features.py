"""Flare history fusion, the shared train/rollout input function, and the on-disk embedding cache."""

from pathlib import Path

import numpy as np
import pytest
import torch

from eval.collect import collect_demos
from stp.data.lerobot import open_dataset
from eval.features import (
    History,
    dataset_fingerprint,
    encode_frames,
    fuse_history,
    history_indices,
    iter_frames,
    load_demos,
    policy_inputs,
)
from stp.errors import DataError
from stp.formats.random_init import random_encoder

CAMERA = "top_cap2"


def shared_demos(tmp_path_factory) -> Path:
    """demos/{task}: two real expert episodes of drawer-open (64 px, 30 steps), the `stp demos` layout.

    Collected once per test session (tests/test_bc.py uses the same folder)."""
    folder = tmp_path_factory.getbasetemp() / "bc-demos"
    if not (folder / "drawer-open" / "meta" / "info.json").is_file():
        collect_demos("metaworld", ["drawer-open"], folder / "drawer-open", num_episodes=2, image_size=64, horizon=30,
                      keep_failed=True, progress=False)
    return folder


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return shared_demos(tmp_path_factory) / "drawer-open"


def test_flare_fusion_on_a_known_sequence():
    # Two episodes (rows 0-3 and 4-5); e_t = [t, 10 t] so every difference is visible.
    episode = torch.tensor([0, 0, 0, 0, 1, 1])
    e = torch.stack([torch.arange(6.0), 10 * torch.arange(6.0)], dim=1)
    index = history_indices(episode, 3)
    assert index.tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [4, 4, 4], [4, 4, 5]]
    fused = fuse_history(e[index])
    # [e_{t-1} - e_{t-2}, e_t - e_{t-1}, e_t]
    assert fused[0].tolist() == [0, 0, 0, 0, 0, 0]
    assert fused[1].tolist() == [0, 0, 1, 10, 1, 10]
    assert fused[3].tolist() == [1, 10, 1, 10, 3, 30]
    assert fused[4].tolist() == [0, 0, 0, 0, 4, 40]  # first frame of episode 2 repeated
    assert fused[5].tolist() == [0, 0, 1, 10, 5, 50]
    # k = 1 is e_t; general k (the reference's loop): k-1 consecutive differences, then e_t.
    assert torch.equal(fuse_history(e[history_indices(episode, 1)]), e)
    k4 = fuse_history(e[history_indices(episode, 4)])
    assert k4[3].tolist() == [1, 10, 1, 10, 1, 10, 3, 30] and k4[2].tolist() == [0, 0, 1, 10, 1, 10, 2, 20]
    # Views concatenated in order, proprio last.
    other, proprio = -e, torch.tensor([[7.0]] * 6)
    x = policy_inputs([e[index], other[index]], proprio)
    assert torch.equal(x, torch.cat([fused, fuse_history(other[index]), proprio], dim=1))
    assert torch.equal(policy_inputs([e[index]], torch.zeros(6, 0)), fused)  # no proprio


def test_running_history_matches_training_windows():
    """The rollout's History gives exactly the rows history_indices gives on the demo sequence."""
    e = torch.randn(7, 5)
    history = History(3)
    rows = [policy_inputs(history.reset([e[:1]]))]
    rows += [policy_inputs(history.push([e[t : t + 1]])) for t in range(1, 7)]
    assert torch.equal(torch.cat(rows), policy_inputs([e[history_indices(torch.zeros(7), 3)]]))
    # Dropping finished episodes keeps the others' windows.
    history.reset([e[:3]])
    history.select(torch.tensor([True, False, True]))
    assert torch.equal(history.windows[0][:, -1], e[[0, 2]])


def test_cache_reused_and_invalidated_on_real_demos(demos, tmp_path):
    cache = tmp_path / "cache"
    encoder = random_encoder("vit_tiny_patch16", 64, seed=0)
    first = load_demos(encoder, demos, [CAMERA], cache, progress=False)
    assert first.cache_hits == {CAMERA: False} and first.cache_files[CAMERA].is_file()
    assert first.cache_files[CAMERA].with_suffix(".json").is_file()
    # The cached embeddings are the encoder's embeddings of the dataset's frames.
    frames = np.concatenate(list(iter_frames(open_dataset(demos), CAMERA)))
    assert frames.shape == (60, 64, 64, 3) and frames.dtype == np.uint8
    torch.testing.assert_close(first.embeddings[CAMERA], encode_frames(encoder, frames, batch_size=7))
    assert first.actions.shape == (60, 4) and first.proprio.shape == (60, 4) and first.num_episodes == 2
    assert first.inputs([CAMERA], 3, True).shape == (60, 3 * 192 + 4)

    second = load_demos(encoder, demos, [CAMERA], cache, progress=False)
    assert second.cache_hits == {CAMERA: True} and second.cache_files == first.cache_files
    assert torch.equal(second.embeddings[CAMERA], first.embeddings[CAMERA])

    # Another encoder (other weights) and the same weights at another image size: new keys.
    other = load_demos(random_encoder("vit_tiny_patch16", 64, seed=1), demos, [CAMERA], cache, progress=False)
    assert other.cache_hits == {CAMERA: False} and other.cache_files != first.cache_files
    assert not torch.allclose(other.embeddings[CAMERA], first.embeddings[CAMERA])
    resized = load_demos(random_encoder("vit_tiny_patch16", 32, seed=0), demos, [CAMERA], cache, progress=False)
    assert resized.cache_hits == {CAMERA: False} and resized.cache_files != first.cache_files
    # An encoder changed in place (e.g. fine-tuned) is a new key too.
    changed = random_encoder("vit_tiny_patch16", 64, seed=0)
    with torch.no_grad():
        changed.backbone.norm.weight.add_(0.5)
    assert load_demos(changed, demos, [CAMERA], cache, progress=False).cache_hits == {CAMERA: False}
    assert len(list(cache.glob("*.safetensors"))) == 4 and not list(cache.glob("*.tmp"))


@pytest.mark.slow
def test_recollected_demos_with_the_same_shape_are_a_new_key(demos, tmp_path):
    other = tmp_path / "drawer-open"
    collect_demos("metaworld", ["drawer-open"], other, num_episodes=2, base_seed=7, image_size=64, horizon=30,
                  keep_failed=True, progress=False)
    assert (other / "meta" / "info.json").read_text() == (demos / "meta" / "info.json").read_text()
    assert dataset_fingerprint(other) != dataset_fingerprint(demos)


def test_first_episodes_and_missing_camera(demos, tmp_path):
    encoder = random_encoder("vit_tiny_patch16", 64, seed=0)
    data = load_demos(encoder, demos, [CAMERA], tmp_path, progress=False)
    one = data.first_episodes(1)
    assert one.num_episodes == 1 and len(one.actions) == 30 and one.rows.tolist() == list(range(30))
    with pytest.raises(DataError, match="no camera 'corner'.*top_cap2"):
        load_demos(encoder, demos, ["corner"], tmp_path, progress=False)
    with pytest.raises(DataError, match="no demos of task 'hammer'.*drawer-open"):
        load_demos(encoder, demos, [CAMERA], tmp_path, progress=False, task="hammer")


@pytest.mark.slow
def test_video_stored_demos_embed_like_image_ones(tmp_path):
    """Demos stored as video when asked (AV1); frames decode to uint8 and go through the same cache."""
    root = tmp_path / "drawer-open"
    collect_demos("metaworld", ["drawer-open"], root, num_episodes=2, image_size=144, horizon=6, keep_failed=True, progress=False,
                  video=True)
    dataset = open_dataset(root)
    assert dataset.meta.features[f"observation.images.{CAMERA}"]["dtype"] == "video"
    frames = np.concatenate(list(iter_frames(dataset, CAMERA)))
    assert frames.shape == (12, 144, 144, 3) and frames.dtype == np.uint8 and 0 < frames.mean() < 255
    # One decode per episode gives LeRobot's own per-frame decoding (float in [0, 1]).
    one_by_one = torch.stack([dataset[i][f"observation.images.{CAMERA}"] for i in range(12)])
    torch.testing.assert_close(torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255, one_by_one, atol=1 / 255, rtol=0)
    data = load_demos(random_encoder("vit_tiny_patch16", 64), root, [CAMERA], tmp_path / "cache", progress=False)
    assert data.embeddings[CAMERA].shape == (12, 192) and torch.isfinite(data.embeddings[CAMERA]).all()
