"""stp.data on real files written here: mp4/webm/mkv/avi/mov videos (PyAV), an EgoClip-style
manifest with PNG frame folders, LeRobot v3.0 datasets (image and video features).

Every frame encodes its own index in its colour (red = 30 + 20 * (i // 10), green = 30 + 20 * (i % 10),
uniform over the frame, so crops keep it) and carries the same static blue pattern (a 2-D ramp, so
any two frames given the same crop and flip come out with identical blue channels).
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import shutil
from pathlib import Path

import av
import numpy as np
import pytest
import torch

from stp.config import ConfigError, from_dict
from stp.data import (
    ClipDataset,
    DataConfig,
    DataError,
    EgoClipSource,
    LeRobotSource,
    VideoFolderSource,
    build_dataset,
    make_loader,
)
from stp.data.transforms import IMAGENET_MEAN, IMAGENET_STD

H, W = 48, 64


def frame_image(i: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = 30 + 20 * (i // 10)
    img[..., 1] = 30 + 20 * (i % 10)
    y, x = np.mgrid[0:H, 0:W]
    img[..., 2] = 2 * x + 2 * y
    return img


def write_video(path: Path, num_frames: int, codec: str = "libx264", fps: int = 30) -> Path:
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        if codec == "libx264":
            stream.options = {"crf": "8"}
        for i in range(num_frames):
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame_image(i), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def to_uint8(frames: torch.Tensor) -> np.ndarray:
    """Undo the normalisation: (T, 3, h, w) float -> (T, h, w, 3) float in [0, 255]."""
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return ((frames * std + mean) * 255).permute(0, 2, 3, 1).numpy()


def frame_indices(frames: torch.Tensor) -> list[int]:
    """Recover each frame's index from its colour."""
    out = []
    for img in to_uint8(frames):
        r, g = img[4:-4, 4:-4, 0].mean(), img[4:-4, 4:-4, 1].mean()
        out.append(int(round((r - 30) / 20)) * 10 + int(round((g - 30) / 20)))
    return out


def is_flipped(frame_u8: np.ndarray) -> bool:
    blue = frame_u8[..., 2]
    return blue[:, :4].mean() > blue[:, -4:].mean()


@pytest.fixture(scope="module")
def video_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("videos")
    write_video(root / "long.mp4", 90)
    (root / "sub").mkdir()
    write_video(root / "sub" / "other.webm", 80, codec="libvpx-vp9")
    write_video(root / "sub" / "c.mkv", 70)
    write_video(root / "d.avi", 66, codec="mpeg4")
    write_video(root / "e.mov", 64)
    return root


def write_egoclip(root: Path, clips: dict[tuple[str, str, int], int], extra_rows: list[dict] = ()) -> Path:
    """Frame folders + a manifest; clips: (video_uid, narration_source, narration_ind) -> length."""
    from PIL import Image

    rows = []
    for (uid, narration_source, ind), length in clips.items():
        folder = root / "frames" / uid / f"{narration_source}_{ind}_clip"
        folder.mkdir(parents=True)
        for i in range(length):
            Image.fromarray(frame_image(i)).save(folder / f"{i}.png")
        rows.append({"video_uid": uid, "narration_source": narration_source, "narration_ind": ind,
                     "clip_text": "#C C does something", "length": length})
    rows.extend(extra_rows)
    manifest = root / "egoclip.csv"
    header = ["video_uid", "narration_source", "narration_ind", "clip_text", "length", "narration_time"]
    lines = ["\t".join(header)] + ["\t".join(str(row.get(k, "0")) for k in header) for row in rows]
    manifest.write_text("\n".join(lines) + "\n")
    return manifest


@pytest.fixture(scope="module")
def egoclip(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("egoclip")
    manifest = write_egoclip(
        root,
        {("uid-a", "narration_pass_1", 0): 100, ("uid-a", "narration_pass_1", 7): 40, ("uid-b", "narration_pass_2", 3): 12},
        extra_rows=[{"video_uid": "uid-missing", "narration_source": "narration_pass_1", "narration_ind": 1, "length": 80}],
    )
    return root / "frames", manifest


def write_lerobot(root: Path, episodes: list[int], cameras=("observation.images.top", "observation.images.wrist"),
                  use_videos: bool = False) -> Path:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dtype = "video" if use_videos else "image"
    features = {cam: {"dtype": dtype, "shape": (H, W, 3), "names": ["height", "width", "channels"]} for cam in cameras}
    features["action"] = {"dtype": "float32", "shape": (2,), "names": None}
    features["observation.state"] = {"dtype": "float32", "shape": (3,), "names": None}
    ds = LeRobotDataset.create(repo_id=f"local/{root.name}", root=root, fps=10, features=features, use_videos=use_videos)
    for ep, length in enumerate(episodes):
        for i in range(length):
            frame = {cam: frame_image(i) for cam in cameras}
            frame.update(action=np.array([ep, i], np.float32), task="move", **{"observation.state": np.zeros(3, np.float32)})
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def lerobot_images(tmp_path_factory) -> Path:
    return write_lerobot(tmp_path_factory.mktemp("lr") / "demos_img", [30, 25])


# ------------------------------------------------------------------------------------------------
# Sampling
# ------------------------------------------------------------------------------------------------


def test_video_pairs_are_exactly_interval_apart(video_dir, tmp_path):
    source = VideoFolderSource(video_dir, cache_dir=tmp_path)
    assert sorted(c.clip_id for c in source.clips) == ["d.avi", "e.mov", "long.mp4", "sub/c.mkv", "sub/other.webm"]
    assert {c.clip_id: c.num_frames for c in source.clips}["sub/other.webm"] == 80
    dataset = ClipDataset([source], num_frames=2, frame_interval=16, image_size=32, frames_per_sample=10)
    assert len(dataset) == sum(c.num_frames // 10 for c in source.clips)
    for epoch in range(2):
        dataset.set_epoch(epoch)
        for i in range(len(dataset)):
            _, clip = dataset.clip_of(i)
            sample = dataset[i]
            assert sample["frames"].shape == (2, 3, 32, 32) and sample["frames"].dtype == torch.float32
            start, future = frame_indices(sample["frames"])
            assert future - start == 16, (clip.clip_id, start, future)
            assert 20 <= start < clip.num_frames - 30  # the released rule for clips of > 60 frames


def test_fixed_sampling_many_frames_and_interval_range(video_dir, tmp_path):
    source = VideoFolderSource(video_dir, cache_dir=tmp_path)
    clip16 = ClipDataset([source], num_frames=16, frame_interval=4, image_size=16, augment=False)
    for i in range(len(clip16)):
        idx = frame_indices(clip16[i]["frames"])
        assert np.all(np.diff(idx) == 4) and idx[0] >= 0 and idx[-1] < clip16.clip_of(i)[1].num_frames
    ranged = ClipDataset([source], num_frames=2, interval_range=(8, 24), image_size=16, frames_per_sample=5)
    gaps = set()
    for i in range(len(ranged)):
        start, future = frame_indices(ranged[i]["frames"])
        gaps.add(future - start)
    assert gaps <= set(range(8, 25)) and len(gaps) >= 8
    single = ClipDataset([source], num_frames=1, image_size=16, frames_per_sample=5)
    seen = {frame_indices(single[i]["frames"])[0] for i in range(len(single))}
    assert single[0]["frames"].shape == (1, 3, 16, 16) and len(seen) > 20


def test_egoclip_layout_released_short_clip_rule_and_missing_rows(egoclip, caplog):
    root, manifest = egoclip
    with caplog.at_level(logging.WARNING):
        source = EgoClipSource(root, manifest)
    assert source.skipped["unreadable"] == 1 and "uid-missing" in caplog.text
    ids = {c.clip_id: c.num_frames for c in source.clips}
    assert ids == {"uid-a/narration_pass_1_0_clip": 100, "uid-a/narration_pass_1_7_clip": 40,
                   "uid-b/narration_pass_2_3_clip": 12}
    dataset = ClipDataset([source], num_frames=2, frame_interval=16, image_size=24, max_unreadable_fraction=0.3)
    starts, futures = {}, {}
    for epoch in range(40):
        dataset.set_epoch(epoch)
        for i in range(len(dataset)):
            n = dataset.clip_of(i)[1].num_frames
            start, future = frame_indices(dataset[i]["frames"])
            starts.setdefault(n, set()).add(start)
            futures.setdefault(n, set()).add(future)
            if n > 60:
                assert future - start == 16 and 20 <= start < n - 30
    # 40 frames: start ~ U[0, 2 + int(0.3 * 40)) = [0, 14), future ~ U[int(0.7 * 40) - 2, 40) = [26, 40)
    assert starts[40] <= set(range(0, 14)) and futures[40] <= set(range(26, 40))
    assert len(starts[40]) >= 8 and len(futures[40]) >= 8
    # 12 frames: [0, 5) and [6, 12): the interval plays no part for short clips
    assert starts[12] <= set(range(0, 5)) and futures[12] <= set(range(6, 12))


def test_every_frame_gets_the_same_crop_and_flip(egoclip):
    root, manifest = egoclip
    dataset = ClipDataset([EgoClipSource(root, manifest)], num_frames=2, frame_interval=16, image_size=32,
                          max_unreadable_fraction=0.3)
    flips, blues = [], []
    for epoch in range(12):
        dataset.set_epoch(epoch)
        for i in range(len(dataset)):
            current, future = to_uint8(dataset[i]["frames"])
            assert frame_indices(dataset[i]["frames"])[0] != frame_indices(dataset[i]["frames"])[1]
            # PNG frames are lossless: an identical crop + flip gives identical blue channels.
            np.testing.assert_allclose(current[..., 2], future[..., 2], atol=1e-3)
            flips.append(is_flipped(current))
            blues.append(current[..., 2])
    assert 0.25 < np.mean(flips) < 0.75  # horizontal flip with p = 0.5
    distinct = {np.round(b, 1).tobytes() for b in blues}
    assert len(distinct) > len(blues) // 2  # crops differ from sample to sample


def test_no_augmentation_is_a_plain_resize(egoclip):
    root, manifest = egoclip
    dataset = ClipDataset([EgoClipSource(root, manifest)], num_frames=1, image_size=H, augment=False,
                          max_unreadable_fraction=0.3)
    frames = to_uint8(dataset[0]["frames"])[0]
    index = frame_indices(dataset[0]["frames"])[0]
    # 64x48 -> 48x48: only the width is resampled; the blue ramp keeps its vertical profile exactly
    np.testing.assert_allclose(frames[:, 0, 0], frame_image(index)[:, 0, 0], atol=0.01)
    np.testing.assert_allclose(frames[:, :, 2].mean(), frame_image(index)[:, :, 2].mean(), atol=1.0)


def test_released_pair_matches_the_release_support():
    """The support of `released_pair` is the release's `_sample_indices` (numpy randint, high exclusive)."""
    from stp.data import released_pair

    rng = np.random.default_rng(0)

    def support(n, d, draws=3000):
        pairs = [released_pair(n, d, 0.3, rng) for _ in range(draws)]
        return {p[0] for p in pairs}, {p[1] for p in pairs}, {p[1] - p[0] for p in pairs}

    starts, ends, gaps = support(100, 16)
    assert starts == set(range(20, 70)) and gaps == {16}  # randint(20, 100 - 30), start + 16
    starts, ends, gaps = support(20000, 16, draws=20000)
    assert min(starts) == 20 and max(starts) < 10240 - 10 - 30 and gaps == {16}  # length capped at 10230
    starts, ends, gaps = support(61, 16)
    assert starts == set(range(20, 31)) and gaps == {16}
    starts, ends, _ = support(60, 16)  # 60 is a short clip: randint(0, 2 + 18), randint(42 - 2, 60)
    assert starts == set(range(0, 20)) and ends == set(range(40, 60))
    starts, ends, gaps = support(100, 40)  # d > 30: the start range shrinks so the future frame stays in the clip
    assert starts == set(range(20, 60)) and gaps == {40}
    starts, ends, _ = support(5, 16)  # randint(0, 3), randint(1, 5): clamped and put in time order
    assert starts | ends <= set(range(5)) and all(p[0] <= p[1] for p in (released_pair(5, 16, 0.3, rng) for _ in range(200)))


def test_crop_boxes_follow_random_resized_crop():
    from stp.data import random_resized_crop_box

    rng = np.random.default_rng(0)
    for _ in range(500):
        box = random_resized_crop_box(rng, 256, 320, (0.8, 1.0), (3 / 4, 4 / 3))
        area = box.height * box.width / (256 * 320)
        assert 0.79 <= area <= 1.0 and 3 / 4 - 0.02 <= box.width / box.height <= 4 / 3 + 0.02
        assert 0 <= box.top <= 256 - box.height and 0 <= box.left <= 320 - box.width
    fallback = random_resized_crop_box(rng, 10, 100, (0.99, 1.0), (1.0, 1.0))  # impossible: centre crop
    assert (fallback.height, fallback.width, fallback.left) == (10, 10, 45)


# ------------------------------------------------------------------------------------------------
# Determinism, workers, resume
# ------------------------------------------------------------------------------------------------


def test_samples_depend_only_on_seed_epoch_index(video_dir, tmp_path):
    def build(seed):
        return ClipDataset([VideoFolderSource(video_dir, cache_dir=tmp_path)], num_frames=2, interval_range=(8, 24),
                           image_size=24, frames_per_sample=20, seed=seed)

    a, b, other_seed = build(0), build(0), build(1)
    for ds in (a, b, other_seed):
        ds.set_epoch(3)
    order = [5, 0, 7, 2]
    for i in order:
        torch.testing.assert_close(a[i]["frames"], b[i]["frames"], rtol=0, atol=0)
    assert any(not torch.equal(a[i]["frames"], other_seed[i]["frames"]) for i in order)
    before = a[4]["frames"]
    a.set_epoch(4)
    assert not torch.equal(before, a[4]["frames"])
    a.set_epoch(3)
    torch.testing.assert_close(before, a[4]["frames"], rtol=0, atol=0)


def test_loader_workers_follow_set_epoch(video_dir, tmp_path):
    dataset = ClipDataset([VideoFolderSource(video_dir, cache_dir=tmp_path)], num_frames=2, frame_interval=16,
                          image_size=16, frames_per_sample=30, seed=7)
    loader = make_loader(dataset, batch_size=3, sampler=None, num_workers=2)
    assert loader.persistent_workers and not loader.pin_memory
    reference = ClipDataset([VideoFolderSource(video_dir, cache_dir=tmp_path)], num_frames=2, frame_interval=16,
                            image_size=16, frames_per_sample=30, seed=7)
    for epoch in (0, 1, 5):
        dataset.set_epoch(epoch)
        reference.set_epoch(epoch)
        batches = list(loader)
        assert len(batches) == len(dataset) // 3
        for b, batch in enumerate(batches):
            expected = torch.stack([reference[3 * b + k]["frames"] for k in range(3)])
            torch.testing.assert_close(batch["frames"], expected, rtol=0, atol=0)
            assert batch["replaced"].tolist() == [0, 0, 0]


def test_video_index_is_cached_and_refreshed(video_dir, tmp_path):
    VideoFolderSource(video_dir, cache_dir=tmp_path)
    (index_path,) = list(tmp_path.glob("videos-*.json"))
    data = json.loads(index_path.read_text())
    assert data["files"]["long.mp4"]["frames"] == 90 and not list(video_dir.glob("*.json"))
    data["files"]["long.mp4"]["frames"] = 77  # the cached count is what a second open uses
    index_path.write_text(json.dumps(data))
    assert {c.clip_id: c.num_frames for c in VideoFolderSource(video_dir, cache_dir=tmp_path).clips}["long.mp4"] == 77
    copy = tmp_path / "copy"
    shutil.copytree(video_dir, copy)
    os.utime(copy / "long.mp4", ns=(1, 1))
    assert {c.clip_id: c.num_frames for c in VideoFolderSource(copy, cache_dir=tmp_path).clips}["long.mp4"] == 90


# ------------------------------------------------------------------------------------------------
# LeRobot datasets
# ------------------------------------------------------------------------------------------------


def test_lerobot_episodes_cameras_and_actions(lerobot_images):
    source = LeRobotSource(lerobot_images)
    assert [c.clip_id for c in source.clips] == [
        "episode_0/observation.images.top", "episode_0/observation.images.wrist",
        "episode_1/observation.images.top", "episode_1/observation.images.wrist"]
    assert [c.num_frames for c in source.clips] == [30, 30, 25, 25] and source.clips[0].fps == 10
    top = LeRobotSource(lerobot_images, camera_keys=["observation.images.top"])
    dataset = ClipDataset([top], num_frames=16, frame_interval=1, image_size=16, with_actions=True)
    for epoch in range(3):
        dataset.set_epoch(epoch)
        for i in range(len(dataset)):
            sample = dataset[i]
            idx = frame_indices(sample["frames"])
            assert sample["actions"].shape == (16, 2) and np.all(np.diff(idx) == 1)
            assert sample["actions"][:, 0].eq(i).all()  # episode i
            assert sample["actions"][:, 1].tolist() == idx  # each frame's own action
    with pytest.raises(DataError, match="observation.images.side"):
        LeRobotSource(lerobot_images, camera_keys=["observation.images.side"])
    # Picklable without its open LeRobotDataset (spawn-started workers, DDP): reopens lazily, same samples.
    clone = pickle.loads(pickle.dumps(dataset))
    assert clone.sources[0]._dataset is None
    torch.testing.assert_close(clone[1]["frames"], dataset[1]["frames"], rtol=0, atol=0)


def test_lerobot_video_features_and_several_datasets(lerobot_images, tmp_path):
    videos = write_lerobot(tmp_path / "demos_vid", [24], cameras=("observation.images.top",), use_videos=True)
    cfg = from_dict(DataConfig, {
        "sources": [{"kind": "lerobot", "path": str(videos)},
                    {"kind": "lerobot", "path": str(lerobot_images), "camera_keys": ["observation.images.wrist"]}],
        "image_size": 16, "num_frames": 2, "frame_interval": 4, "sampling": "fixed", "with_actions": True,
    })
    dataset = build_dataset(cfg, seed=0)
    assert len(dataset) == 3 and isinstance(dataset.clip_of(0)[0], LeRobotSource)
    for epoch in range(4):
        dataset.set_epoch(epoch)
        for i in range(3):
            sample = dataset[i]
            start, future = frame_indices(sample["frames"])
            assert future - start == 4 and sample["actions"][:, 1].tolist() == [start, future]


# ------------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------------


def test_missing_and_empty_paths_name_the_path(tmp_path):
    with pytest.raises(DataError, match="nowhere/videos"):
        VideoFolderSource(tmp_path / "nowhere" / "videos", cache_dir=tmp_path)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("no videos here")
    with pytest.raises(DataError, match="no video files"):
        VideoFolderSource(tmp_path / "empty", cache_dir=tmp_path)
    with pytest.raises(DataError, match="meta/info.json"):
        LeRobotSource(tmp_path / "empty")
    assert not (tmp_path / "empty" / "meta").exists()  # nothing created in the user's folder
    bad_manifest = tmp_path / "bad.csv"
    bad_manifest.write_text("video_uid,clip_text\nabc,hello\n")
    with pytest.raises(DataError, match="narration_source, narration_ind, length"):
        EgoClipSource(tmp_path, bad_manifest)


def test_corrupt_videos_are_skipped_and_counted(video_dir, tmp_path, caplog):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for name in ("long.mp4", "e.mov", "d.avi"):
        shutil.copy(video_dir / name, folder / name)
    (folder / "broken.mp4").write_bytes(os.urandom(3000))
    (folder / "truncated.mkv").write_bytes((video_dir / "sub" / "c.mkv").read_bytes()[:300])
    with caplog.at_level(logging.WARNING):
        source = VideoFolderSource(folder, cache_dir=tmp_path)
    assert source.skipped["unreadable"] == 2 and len(source.clips) == 3
    assert "broken.mp4" in caplog.text and "truncated.mkv" in caplog.text
    dataset = ClipDataset([source], num_frames=2, image_size=16, max_unreadable_fraction=0.5)
    assert dataset.skipped["unreadable"] == 2 and len(dataset) == 3
    with pytest.raises(DataError, match=r"2 of 5 clips cannot be read.*max_unreadable_fraction=0.1"):
        ClipDataset([VideoFolderSource(folder, cache_dir=tmp_path)], num_frames=2, max_unreadable_fraction=0.1)
    only_bad = tmp_path / "only_bad"
    only_bad.mkdir()
    shutil.copy(folder / "broken.mp4", only_bad / "a.mp4")
    shutil.copy(folder / "broken.mp4", only_bad / "b.webm")
    with pytest.raises(DataError, match="no usable clip.*skipped"):
        ClipDataset([VideoFolderSource(only_bad, cache_dir=tmp_path)], num_frames=2, max_unreadable_fraction=1.0)


def test_clips_too_short_for_fixed_sampling_are_skipped(egoclip):
    root, manifest = egoclip
    dataset = ClipDataset([EgoClipSource(root, manifest)], num_frames=4, frame_interval=16, max_unreadable_fraction=0.3)
    assert dataset.skipped["too short"] == 2 and len(dataset) == 1  # 40 and 12 frames < 3 * 16 + 1
    with pytest.raises(DataError, match="no usable clip"):
        ClipDataset([EgoClipSource(root, manifest)], num_frames=16, frame_interval=16, max_unreadable_fraction=0.3)


def test_a_file_that_breaks_at_read_time_is_replaced_and_counted(tmp_path):
    manifest = write_egoclip(tmp_path, {("u1", "narration_pass_1", 0): 70, ("u2", "narration_pass_1", 1): 70,
                                        ("u3", "narration_pass_1", 2): 70})
    source = EgoClipSource(tmp_path / "frames", manifest)
    dataset = ClipDataset([source], num_frames=2, frame_interval=16, image_size=16, seed=3)
    broken = dataset.clip_of(1)[1].clip_id
    for png in (tmp_path / "frames" / broken).glob("*.png"):
        png.write_bytes(b"not a png")
    first = dataset[1]
    assert first["replaced"].item() >= 1 and dataset.replaced == first["replaced"].item()
    torch.testing.assert_close(dataset[1]["frames"], first["frames"], rtol=0, atol=0)  # the same replacement
    loader = make_loader(dataset, batch_size=3, num_workers=1, drop_last=False)
    batch = next(iter(loader))
    assert batch["frames"].shape == (3, 2, 3, 16, 16) and batch["replaced"][1] >= 1 and batch["replaced"][0] == 0
    shutil.rmtree(tmp_path / "frames")
    with pytest.raises(DataError, match="could not be read"):
        dataset[0]


def test_data_config_is_strict_and_validated(egoclip, tmp_path):
    root, manifest = egoclip
    with pytest.raises(ConfigError, match="frame_intervall"):
        from_dict(DataConfig, {"sources": [], "frame_intervall": 4})
    with pytest.raises(ConfigError, match="unknown key.*camera"):
        from_dict(DataConfig, {"sources": [{"kind": "videos", "path": "x", "camera": "top"}]})
    cfg = from_dict(DataConfig, {"sources": [{"kind": "tapes", "path": "x"}]})
    with pytest.raises(DataError, match=r"data.sources\[0\].kind is 'tapes'"):
        build_dataset(cfg, seed=0)
    cfg = from_dict(DataConfig, {
        "sources": [{"kind": "egoclip", "path": str(root), "manifest": str(manifest)}],
        "image_size": 16, "interval_range": [8, 24], "max_unreadable_fraction": 0.3,
        "augment": {"scale": [0.5, 1.0], "interpolation": "bilinear"},
    })
    dataset = build_dataset(cfg, seed=0)
    assert dataset.interval_range == (8, 24) and dataset.transform.scale == (0.5, 1.0)
    assert dataset[0]["frames"].shape == (2, 3, 16, 16)
