"""STP toolkit: a shared ViT encoder pre-trained by MAE, STP or MaskViT, for robot control."""

import os
import warnings

# Nothing is ever fetched from a hub: datasets and weights are local files.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")  # LeRobot datasets: no "Map" bars per episode
warnings.filterwarnings("ignore", message="Cannot enable progress bars", category=UserWarning)  # LeRobot re-enables them
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")


def load_encoder(spec, **options):
    """Any supported checkpoint (a path, `FORMAT:PATH` or `random:ARCH`) as a frozen encoder (stp.formats)."""
    from stp.formats import load_encoder as _load_encoder

    return _load_encoder(spec, **options)


__all__ = ["load_encoder"]
