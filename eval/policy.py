"""Behaviour-cloning policies on frozen features: the reference BatchNorm MLP and the R3M variant.

`mlp3_relu` is CortexBench's `BatchNormMLP` (mjrl `FCNetworkWithBatchNorm`): BatchNorm1d on the
input, hidden (256, 256, 256) with ReLU, dropout 0, and the last layer's weight and bias scaled by
1e-2 at initialisation. `mlp2_tanh` is R3M's Franka-Kitchen policy: the same input BatchNorm,
hidden (256, 256) with tanh. Both are deterministic: the output is the (mean) action.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class PolicySpec:
    hidden: tuple[int, ...]
    nonlinearity: str  # "relu" or "tanh"


POLICIES: dict[str, PolicySpec] = {
    "mlp3_relu": PolicySpec(hidden=(256, 256, 256), nonlinearity="relu"),
    "mlp2_tanh": PolicySpec(hidden=(256, 256), nonlinearity="tanh"),
}


class BatchNormMLP(nn.Module):
    """input BatchNorm1d -> [Linear -> Dropout -> nonlinearity] x len(hidden) -> Linear."""

    def __init__(
        self,
        input_dim: int,
        action_dim: int,
        hidden: tuple[int, ...] = (256, 256, 256),
        nonlinearity: str = "relu",
        dropout: float = 0.0,
        last_layer_scale: float = 1e-2,
    ) -> None:
        super().__init__()
        if nonlinearity not in ("relu", "tanh"):
            raise ValueError(f"nonlinearity must be 'relu' or 'tanh', got {nonlinearity!r}")
        if input_dim < 1 or action_dim < 1:
            raise ValueError(f"input_dim and action_dim must be >= 1, got {input_dim}, {action_dim}")
        self.input_dim, self.action_dim = input_dim, action_dim
        self.input_batchnorm = nn.BatchNorm1d(input_dim)
        sizes = (input_dim, *hidden, action_dim)
        self.fc_layers = nn.ModuleList(nn.Linear(sizes[i], sizes[i + 1]) for i in range(len(sizes) - 1))
        self.nonlinearity = torch.relu if nonlinearity == "relu" else torch.tanh
        self.dropout = nn.Dropout(dropout)
        with torch.no_grad():  # "make weights small": the last layer's weight and bias, as in mjrl
            self.fc_layers[-1].weight.mul_(last_layer_scale)
            self.fc_layers[-1].bias.mul_(last_layer_scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.input_batchnorm(x)
        for layer in self.fc_layers[:-1]:
            out = self.nonlinearity(self.dropout(layer(out)))
        return self.fc_layers[-1](out)


def make_policy(name: str, input_dim: int, action_dim: int) -> BatchNormMLP:
    """The policy called `name` ("mlp3_relu" or "mlp2_tanh"; a SuiteProtocol's `bc_policy`)."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; expected one of {sorted(POLICIES)}")
    spec = POLICIES[name]
    return BatchNormMLP(input_dim, action_dim, spec.hidden, spec.nonlinearity)
