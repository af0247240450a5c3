"""The control rows of a BC table: encoders that see the simulator state, nothing, or raw pixels.

    stp bc --encoder state ...   the privileged state (demos: `observation.environment_state`;
                                 rollouts: `Observation.state`): MetaWorld's full 39-D observation,
                                 DMControl's physics observations, the kitchen's joint + object state
    stp bc --encoder blind ...   no image features: a constant, so the policy sees only the suite's
                                 proprio (MetaWorld, kitchen) or nothing at all (DMControl)
    stp bc --encoder pixels ...  the frame itself, area-downsampled to 16x16 RGB in [0, 1] (768-D):
                                 the "no representation" row of a probe (`stp probe`)

They go through the same `stp bc` path as every image encoder (demos, seeds, history fusion,
policy, training, rollouts, records); only where the vector comes from differs. A state or blind
vector does not depend on the camera, so they get one view (`views`), whatever the protocol's
cameras. Records carry `encoder.control` (the kind), and reports label them as controls.

The positive control is an image encoder (a checkpoint of the `state` objective, stp/models/state.py, trained to
regress the privileged state from frames); `stp bc` records it with `encoder.control: "positive"`.
"""

from __future__ import annotations

import hashlib
from typing import Any, Sequence

import numpy as np
import torch

from stp.data.sources import STATE_KEY  # the privileged state column every demo records

CONTROLS = ("state", "blind", "pixels")
POSITIVE = "positive"  # encoder.control of a checkpoint of the supervised `state` objective (the positive control)
PIXELS_SIZE = 16


def is_control(spec: Any) -> bool:
    """Whether an `--encoder` spec names a control row."""
    return isinstance(spec, str) and spec in CONTROLS


class ControlEncoder(torch.nn.Module):
    """A non-learned 'encoder' of one kind (CONTROLS): `embed_observations` in rollouts, `embed_dataset` on demos.

    It is an nn.Module without parameters so that it moves, pickles and switches train/eval like
    the image encoders do."""

    def __init__(self, kind: str):
        super().__init__()
        if kind not in CONTROLS:
            raise ValueError(f"unknown control {kind!r}; expected one of {list(CONTROLS)}")
        self.kind = kind
        self.name = f"{kind} (control)"
        self.image_size = PIXELS_SIZE if kind == "pixels" else 0
        self.precision = "fp32"
        self.embed_dim = 3 * PIXELS_SIZE * PIXELS_SIZE if kind == "pixels" else 1 if kind == "blind" else 0  # state: from the data
        self.fingerprint = hashlib.sha256(f"control|{kind}|v1".encode()).hexdigest()[:16]

    @property
    def uses_images(self) -> bool:
        return self.kind == "pixels"

    def views(self, cameras: Sequence[str]) -> list[tuple[str, ...]]:
        """The camera sets that get a policy: state and blind do not depend on the camera (one view)."""
        return [tuple(cameras)] if self.uses_images else [tuple(cameras[:1])]

    def set_precision(self, precision: str) -> "ControlEncoder":
        return self  # nothing to run at another precision: the vector is the data

    def pixels(self, frames: np.ndarray) -> torch.Tensor:
        """(B, H, W, 3) uint8 -> (B, 768) float32: 16x16 area-downsampled RGB in [0, 1]."""
        x = torch.as_tensor(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
        x = torch.nn.functional.adaptive_avg_pool2d(x, PIXELS_SIZE)
        return x.flatten(1)

    def embed_observations(self, observations: Sequence[Any], cameras: Sequence[str]) -> list[torch.Tensor]:
        """(B, D) per camera for rollout observations (eval.rollout_worker.embed_frames)."""
        if self.kind == "pixels":
            return [self.pixels(np.stack([obs.images[camera] for obs in observations])) for camera in cameras]
        if self.kind == "state":
            vector = torch.from_numpy(np.stack([np.asarray(obs.state, np.float32) for obs in observations]))
        else:
            vector = torch.zeros(len(observations), 1)
        return [vector for _ in cameras[:1] or ("none",)]  # one view; rollouts of these rows render no camera

    def embed_dataset(self, dataset: Any, camera: str) -> torch.Tensor:
        """(N, D) for every frame of a demo dataset (eval.features.embed_camera)."""
        from eval.features import iter_frames, read_columns
        from stp.errors import DataError

        if self.kind == "pixels":
            return torch.cat([self.pixels(frames) for frames in iter_frames(dataset, camera)])
        if self.kind == "blind":
            return torch.zeros(dataset.num_frames, 1)
        if STATE_KEY not in dataset.meta.features:
            raise DataError(f"{dataset.root}: no {STATE_KEY} column (the privileged state that `--encoder state` "
                            "reads); collect the demos again with `stp demos`")
        state = read_columns(dataset, [STATE_KEY])[STATE_KEY].astype(np.float32)
        return torch.from_numpy(state.reshape(dataset.num_frames, -1))

    def forward(self, images: torch.Tensor) -> torch.Tensor:  # pragma: no cover - the image path is never taken
        raise TypeError(f"the {self.kind} control reads observations, not images (embed_observations / embed_dataset)")

    def info(self, name: str = "") -> dict[str, Any]:
        """The `encoder` block of a BC record."""
        return {"name": name or self.name, "path": None, "hash": self.fingerprint, "precision": "fp32",
                "image_size": self.image_size or None, "patch_size": None, "num_tokens": None, "control": self.kind}


def control_encoder(spec: str) -> ControlEncoder:
    return ControlEncoder(spec)
