"""Frame sources, clip sampling and augmentation for every pre-training objective (docs/data.md)."""

from stp.data.config import AugmentConfig, DataConfig, SourceConfig, build_dataset, make_loader
from stp.data.dataset import ClipDataset, released_pair
from stp.data.sources import (
    Clip,
    DataError,
    EgoClipSource,
    FrameSource,
    LeRobotSource,
    VideoFolderSource,
    open_source,
)
from stp.data.transforms import IMAGENET_MEAN, IMAGENET_STD, ClipTransform, random_resized_crop_box

__all__ = [
    "AugmentConfig", "Clip", "ClipDataset", "ClipTransform", "DataConfig", "DataError", "EgoClipSource",
    "FrameSource", "IMAGENET_MEAN", "IMAGENET_STD", "LeRobotSource", "SourceConfig", "VideoFolderSource",
    "build_dataset", "make_loader", "open_source", "random_resized_crop_box", "released_pair",
]
