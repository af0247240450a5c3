"""Reconstruction previews: a PNG grid of input | masked | prediction per sample and frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from stp.io import atomic_write


def save_preview(rows: list[dict[str, torch.Tensor]], mean: tuple, std: tuple, path: Path, max_samples: int = 4) -> np.ndarray:
    """A PNG grid: per sample and frame (current / future), input | masked | prediction; returns the grid as
    an (H, W, 3) uint8 image (what TensorBoard shows beside the PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean_t = torch.tensor(mean).view(1, 3, 1, 1)
    std_t = torch.tensor(std).view(1, 3, 1, 1)
    samples = min(max_samples, rows[0]["input"].shape[0])
    columns = ["input", "masked", "prediction"]
    fig, axes = plt.subplots(samples * len(rows), 3, figsize=(6, 2 * samples * len(rows)), squeeze=False)
    for s in range(samples):
        for r, row in enumerate(rows):
            for c, column in enumerate(columns):
                image = (row[column][s : s + 1].float().cpu() * std_t + mean_t).clamp(0, 1)[0].permute(1, 2, 0).numpy()
                ax = axes[s * len(rows) + r, c]
                ax.imshow(image)
                ax.set_xticks([])
                ax.set_yticks([])
                if c == 0:
                    ax.set_ylabel(row["label"], fontsize=8)
                if s == 0 and r == 0:
                    ax.set_title(column, fontsize=9)
    fig.tight_layout()
    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=100)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image
