"""The positive control of the evaluation: a ViT trained with supervision to regress the privileged state.

`StateRegressionViT` is the shared VisionTransformer plus a linear head on its [CLS] feature; its loss is
the MSE between the head's output and the frame's standardised privileged state
(`observation.environment_state` of LeRobot demos, read with `data.with_states: true`). It is an
ordinary pre-training objective (`state_vit_{size}_patch{p}`, configs/pretrain/cpu_state.yaml), so its
checkpoint goes through the same `stp.load_encoder` -> `stp bc` path as MAE and STP: only the encoder's
tensors are loaded, the head is dropped. Its purpose is to show that the evaluation detects a better
representation when there is one: it must train on demo / corpus seeds, never on evaluation seeds.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from stp.models.objective import Objective, register_objective
from stp.models.vit import VisionTransformer


class StateRegressionViT(VisionTransformer):
    """ViT + Linear(embed_dim, state_dim) on [CLS]; `state_dim` must match the demos' state (MetaWorld 39, kitchen 62)."""

    objective = "state"

    def __init__(self, img_size: int | tuple[int, int] = 224, patch_size: int = 16, in_chans: int = 3, embed_dim: int = 768,
                 depth: int = 12, num_heads: int = 12, mlp_ratio: float = 4.0, state_dim: int = 39):
        super().__init__(img_size, patch_size, in_chans, embed_dim, depth, num_heads, mlp_ratio)
        if state_dim < 1:
            raise ValueError(f"state_dim must be >= 1, got {state_dim}")
        self.state_dim = int(state_dim)
        self.state_head = nn.Linear(self.embed_dim, self.state_dim)

    def forward(self, batch: dict[str, torch.Tensor] | torch.Tensor) -> dict[str, torch.Tensor] | torch.Tensor:
        """A tensor of images: the (B, D) [CLS] feature (the encoder); a training batch: {"loss"}."""
        if not isinstance(batch, dict):
            return super().forward(batch)
        if "states" not in batch:
            raise ValueError("the state objective needs batches with 'states' (set data.with_states: true)")
        target = batch["states"][:, 0]
        if target.shape[-1] != self.state_dim:
            raise ValueError(f"the demos' state has {target.shape[-1]} dims, the model's head {self.state_dim} "
                             f"(set model.kwargs.state_dim: {target.shape[-1]})")
        prediction = self.state_head(super().forward(batch["frames"][:, 0]))
        return {"loss": F.mse_loss(prediction.float(), target.float())}


OBJECTIVE = register_objective(Objective("state", StateRegressionViT))  # the evaluation's positive control
