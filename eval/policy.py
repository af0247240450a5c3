"""Behaviour-cloning policies on frozen features: the reference BatchNorm MLP and the R3M variant.

`mlp3_relu` is CortexBench's `BatchNormMLP` (mjrl `FCNetworkWithBatchNorm`): BatchNorm1d on the
input, hidden (256, 256, 256) with ReLU, dropout 0. `mlp2_tanh` is R3M's Franka-Kitchen policy: the
same input BatchNorm, hidden (256, 256) with tanh. Both are deterministic: the output is the (mean)
action.

"Make weights small" (`small_init`), as each reference does it:
- "input_batchnorm" (mlp3_relu, mjrl): mjrl multiplies `list(model.parameters())[-2:]` by 1e-2.
  `FCNetworkWithBatchNorm` registers its Linear layers before `input_batchnorm`, so those two
  entries are the input BatchNorm's weight and bias (weight 1 -> 0.01, bias stays 0), not the last
  Linear layer the reference's comment names. This module registers in the same order and scales
  the same two entries.
- "last_linear" (mlp2_tanh, R3M): the last Linear layer's weight and bias.
- "none": PyTorch's default init everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

SMALL_INIT_RULES = ("input_batchnorm", "last_linear", "none")


@dataclass(frozen=True)
class PolicySpec:
    hidden: tuple[int, ...]
    nonlinearity: str  # "relu" or "tanh"
    small_init: str  # the reference's "make weights small" rule (SMALL_INIT_RULES)


POLICIES: dict[str, PolicySpec] = {
    "mlp3_relu": PolicySpec(hidden=(256, 256, 256), nonlinearity="relu", small_init="input_batchnorm"),
    "mlp2_tanh": PolicySpec(hidden=(256, 256), nonlinearity="tanh", small_init="last_linear"),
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
        small_init: str = "input_batchnorm",
        init_scale: float = 1e-2,
    ) -> None:
        super().__init__()
        if nonlinearity not in ("relu", "tanh"):
            raise ValueError(f"nonlinearity must be 'relu' or 'tanh', got {nonlinearity!r}")
        if small_init not in SMALL_INIT_RULES:
            raise ValueError(f"small_init must be one of {list(SMALL_INIT_RULES)}, got {small_init!r}")
        if input_dim < 1 or action_dim < 1:
            raise ValueError(f"input_dim and action_dim must be >= 1, got {input_dim}, {action_dim}")
        self.input_dim, self.action_dim = input_dim, action_dim
        sizes = (input_dim, *hidden, action_dim)
        # Registration order as in mjrl: fc_layers, then input_batchnorm (it decides parameters()[-2:]).
        self.fc_layers = nn.ModuleList(nn.Linear(sizes[i], sizes[i + 1]) for i in range(len(sizes) - 1))
        self.nonlinearity = torch.relu if nonlinearity == "relu" else torch.tanh
        self.input_batchnorm = nn.BatchNorm1d(input_dim)
        self.dropout = nn.Dropout(dropout)
        self.small_init = small_init
        scaled = {"input_batchnorm": list(self.parameters())[-2:], "none": [],
                  "last_linear": [self.fc_layers[-1].weight, self.fc_layers[-1].bias]}[small_init]
        with torch.no_grad():
            for parameter in scaled:
                parameter.mul_(init_scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.input_batchnorm(x)
        for layer in self.fc_layers[:-1]:
            out = self.nonlinearity(self.dropout(layer(out)))
        return self.fc_layers[-1](out)


def make_policy(name: str, input_dim: int, action_dim: int, small_init: str = "") -> BatchNormMLP:
    """The policy called `name` ("mlp3_relu" or "mlp2_tanh"; a SuiteProtocol's `bc_policy`) with its
    reference's small-weights rule, or `small_init` (a SuiteProtocol's `bc_small_init`) when given."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; expected one of {sorted(POLICIES)}")
    spec = POLICIES[name]
    return BatchNormMLP(input_dim, action_dim, spec.hidden, spec.nonlinearity, small_init=small_init or spec.small_init)


def action_error(policy: nn.Module, inputs: torch.Tensor, actions: torch.Tensor) -> float:
    """MSE of the policy's actions over the actions' variance (mean over dimensions of both): 1.0 is no
    better than the mean action (the held-out demo action error of `stp bc` and `stp probe`)."""
    policy.eval()
    with torch.inference_mode():
        device = next(policy.parameters()).device
        mse = torch.mean((policy(inputs.to(device)).cpu() - actions) ** 2)
    return float(mse / actions.var(0, unbiased=False).mean().clamp_min(1e-12))
