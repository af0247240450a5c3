"""The one reader and writer of LeRobot v3.0 datasets (local roots, offline, PyAV video decoding).

A dataset is finished when `{root}/meta/info.json` exists: writers build it elsewhere (e.g.
`{root}.partial/dataset`) and rename it into place, so every reader checks only `is_dataset`.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from stp.env import setup_environment
from stp.errors import DataError

# LeRobot warns at import that torchcodec cannot load without system FFmpeg; we decode with pyav.
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)


def is_dataset(root: str | Path) -> bool:
    """Whether `root` holds a finished LeRobot dataset."""
    return (Path(root).expanduser() / "meta" / "info.json").is_file()


def open_dataset(root: str | Path, repo_id: str | None = None):
    """The LeRobot dataset at `root`, read offline; a DataError when `root` is not a finished dataset."""
    setup_environment()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root).expanduser()
    if not is_dataset(root):
        hint = ""
        if root.with_name(root.name + ".partial").exists():
            hint = f" (an unfinished collection is in {root.name}.partial: re-run the same command to resume it)"
        raise DataError(f"{root}: not a LeRobot dataset, {root / 'meta' / 'info.json'} is missing{hint}")
    _check_once(root)  # a missing file would send LeRobot to the Hub for it
    try:
        return LeRobotDataset(repo_id=repo_id or f"local/{root.name}", root=root, video_backend="pyav")
    except Exception as error:  # LeRobot raises many types for damaged metadata
        raise DataError(f"{root}: cannot open the LeRobot dataset ({_reason(error)})") from None


def _reason(error: Exception) -> str:
    """`Type: first line of the message` (at most 200 characters of it), for one-line DataErrors."""
    return f"{type(error).__name__}: {str(error).splitlines()[0][:200] if str(error) else ''}"


_CHECKED: set[tuple] = set()  # datasets check_files passed, keyed by every file's path, size and mtime


def _check_once(root: Path) -> None:
    """check_files once per dataset state and process (a BC run or probe opens one dataset several times):
    a file that changes (size or mtime) since is checked again. Stat calls only, no file opened."""
    try:
        key = (str(root.resolve()), *sorted((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()))
    except OSError:  # a file vanished while listing: check it all
        key = None
    if key is None or key not in _CHECKED:
        check_files(root)
        if key is not None:
            _CHECKED.add(key)


def check_files(root: Path) -> None:
    """Every data and video file the episode metadata names exists and is readable (parquet footers, video
    headers): a DataError naming the first damaged file, never a download."""
    import av
    import pyarrow.parquet as pq

    try:
        info = json.loads((root / "meta" / "info.json").read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DataError(f"{root / 'meta' / 'info.json'}: not readable JSON ({error})") from None
    episode_files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    if not episode_files:
        raise DataError(f"{root}: no episode metadata (meta/episodes/*.parquet is missing)")
    videos = [key for key, feature in info.get("features", {}).items() if feature.get("dtype") == "video"]
    needed: dict[Path, str] = {}
    for path in episode_files:
        try:
            table = pq.read_table(path).to_pydict()
        except Exception as error:  # pyarrow: ArrowInvalid and friends for a truncated file
            raise DataError(f"{path}: damaged parquet file ({str(error).splitlines()[0][:200]})") from None
        for i in range(len(table.get("episode_index", []))):
            needed[root / info["data_path"].format(chunk_index=table["data/chunk_index"][i], file_index=table["data/file_index"][i])] = "data"
            for key in videos:
                needed[root / info["video_path"].format(video_key=key, chunk_index=table[f"videos/{key}/chunk_index"][i],
                                                        file_index=table[f"videos/{key}/file_index"][i])] = "video"
    for path, kind in needed.items():
        if not path.is_file():
            raise DataError(f"{root}: the {kind} file {path.relative_to(root)} is missing (a damaged or partly copied dataset)")
        try:
            if kind == "data":
                pq.read_metadata(path)
            else:
                with av.open(str(path)) as container:
                    container.streams.video[0]
        except Exception as error:
            raise DataError(f"{path}: damaged {kind} file, truncated? ({str(error).splitlines()[0][:200]})") from None


def decode_episode_frames(dataset: Any, episode: int, key: str, timestamps: Sequence[float]) -> np.ndarray:
    """One episode's frames of the video feature `key` at `timestamps` (seconds from the episode's start),
    in one decode call, as uint8 (T, H, W, 3); a one-line DataError naming the file for a damaged video."""
    from lerobot.datasets.video_utils import decode_video_frames

    offset = float(dataset.meta.episodes[episode][f"videos/{key}/from_timestamp"])
    path = Path(dataset.root) / dataset.meta.get_video_file_path(episode, key)
    try:
        frames = decode_video_frames(path, [offset + float(t) for t in timestamps], dataset.tolerance_s, "pyav",
                                     return_uint8=True)
    except Exception as error:  # av / LeRobot errors of a truncated or re-encoded file
        raise DataError(f"{path}: cannot decode episode {episode}'s frames, a damaged video? ({_reason(error)})") from None
    return frames.permute(0, 2, 3, 1).contiguous().numpy()


def write_dataset(
    root: str | Path, name: str, fps: int, features: dict[str, dict], episodes: Iterable[Iterable[dict[str, Any]]]
) -> int:
    """Write `episodes` (each an iterable of frame dicts, `task` included) as a new dataset `local/{name}`
    at `root` (anything there is replaced); returns the number of frames. Not atomic: write to a
    scratch root and rename it into place."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    shutil.rmtree(root, ignore_errors=True)  # a write killed half-way starts over
    use_videos = any(f["dtype"] == "video" for f in features.values())
    codec_log = logging.getLogger("lerobot.configs.video")  # "Using video codec ..." even when frames are PNGs
    level = codec_log.level
    if not use_videos:
        codec_log.setLevel(logging.WARNING)
    try:
        dataset = LeRobotDataset.create(repo_id=f"local/{name}", fps=fps, features=features, root=root,
                                        use_videos=use_videos, image_writer_threads=2)
    finally:
        codec_log.setLevel(level)
    frames = 0
    try:
        for episode in episodes:
            for frame in episode:
                dataset.add_frame(frame)
                frames += 1
            dataset.save_episode()
    finally:
        dataset.finalize()
    images = root / "images"  # LeRobot's scratch folder for PNGs, empty once embedded
    if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
        shutil.rmtree(images)
    return frames
