"""Rollout videos: an MP4 per recorded episode and a PNG grid per (encoder, task).

Frames come from `EnvPool.evaluate(..., record_episodes=k)` (EpisodeResult.frames: camera ->
(T + 1, H, W, 3) uint8, the reset frame then one per step). Camera views are placed side by
side in the protocol's camera order under a header line with the seed, the episode's success
at the last step and its return (and the step, in the video): green for a success, red for a failure.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Sequence

import numpy as np

from stp.io import atomic_write

HEADER = 18  # pixels of the text line above the views
FONT_SIZE = 13
SUCCESS, FAILURE = (20, 110, 40), (150, 25, 25)  # header colours


def _views(result, t: int) -> np.ndarray:
    return np.concatenate([frames[t] for frames in result.frames.values()], axis=1)


def _labelled(image: np.ndarray, text: str, colour: tuple[int, int, int] = (0, 0, 0)) -> np.ndarray:
    """`image` under a header line of `colour` carrying `text` (PIL's built-in font)."""
    from PIL import Image, ImageDraw

    canvas = Image.new("RGB", (image.shape[1], image.shape[0] + HEADER), colour)
    canvas.paste(Image.fromarray(image), (0, HEADER))
    ImageDraw.Draw(canvas).text((3, 1), text, fill=(255, 255, 255), font=_font())
    return np.asarray(canvas)


@functools.lru_cache(maxsize=1)
def _font():
    from PIL import ImageFont

    return ImageFont.load_default(size=FONT_SIZE)  # loaded once, not per frame


def _colour(result) -> tuple[int, int, int]:
    return SUCCESS if result.success else FAILURE


def _label(result, t: int | None = None) -> str:
    step = "" if t is None else f"t={t} "
    return f"seed {result.seed} {step}{'SUCCESS' if result.success else 'FAILURE'} (return {result.episode_return:.1f})"


def episode_video(result, path: str | Path, fps: int = 10) -> Path:
    """One MP4 (H.264, yuv420p) of a recorded episode, its step, success and return on every frame."""
    import av

    if result.frames is None:
        raise ValueError(f"episode {result.seed} was not recorded (evaluate(..., record_episodes=k))")
    steps = len(next(iter(result.frames.values())))
    path = Path(path)
    with atomic_write(path) as tmp:
        with av.open(str(tmp), mode="w") as container:
            stream = None
            for t in range(steps):
                image = _labelled(_views(result, t), _label(result, t), _colour(result))
                image = np.pad(image, ((0, image.shape[0] % 2), (0, image.shape[1] % 2), (0, 0)))  # even sizes for yuv420p
                if stream is None:
                    stream = container.add_stream("libx264", rate=fps)
                    stream.height, stream.width = image.shape[:2]
                    stream.pix_fmt = "yuv420p"
                    stream.options = {"crf": "18"}
                container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
            container.mux(stream.encode(None))
    return path


def episode_grid(results: Sequence, path: str | Path, columns: int = 6, title: str = "") -> Path:
    """A PNG: one row per recorded episode, `columns` evenly spaced steps from reset to the end."""
    from PIL import Image

    recorded = [r for r in results if r.frames is not None]
    if not recorded:
        raise ValueError("no recorded episodes (evaluate(..., record_episodes=k))")
    rows = []
    for result in recorded:
        steps = len(next(iter(result.frames.values())))
        picks = np.unique(np.linspace(0, steps - 1, columns).round().astype(int))
        cells = [_views(result, t) for t in picks]
        cells += [np.zeros_like(cells[0])] * (columns - len(cells))
        rows.append(_labelled(np.concatenate(cells, axis=1), f"{title}  {_label(result)}".strip(), _colour(result)))
    path = Path(path)
    with atomic_write(path) as tmp:
        Image.fromarray(np.concatenate(rows, axis=0)).save(tmp, format="PNG")
    return path


def write_videos(results: Sequence, folder: str | Path, encoder: str, task: str, fps: int = 10) -> list[Path]:
    """`{folder}/{encoder}/{task}/seed{seed}.mp4` per recorded episode and `.../grid.png`."""
    out = Path(folder) / encoder / task
    paths = [episode_video(r, out / f"seed{r.seed}.mp4", fps) for r in results if r.frames is not None]
    return paths + [episode_grid(results, out / "grid.png", title=f"{encoder} {task}")]
