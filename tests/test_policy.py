"""The reference BatchNorm MLP and the R3M variant."""

import pytest
import torch
from torch import nn

from eval.policy import BatchNormMLP, make_policy


def test_mlp3_relu_matches_the_reference_layout():
    torch.manual_seed(0)
    policy = make_policy("mlp3_relu", input_dim=10, action_dim=4)
    assert isinstance(policy.input_batchnorm, nn.BatchNorm1d) and policy.input_batchnorm.num_features == 10
    assert [(l.in_features, l.out_features) for l in policy.fc_layers] == [(10, 256), (256, 256), (256, 256), (256, 4)]
    assert policy.nonlinearity is torch.relu
    # The last layer is the default init scaled by 1e-2 (weight and bias): same draws, 100x smaller.
    torch.manual_seed(0)
    unscaled = BatchNormMLP(10, 4, last_layer_scale=1.0)
    torch.testing.assert_close(policy.fc_layers[-1].weight, 1e-2 * unscaled.fc_layers[-1].weight)
    torch.testing.assert_close(policy.fc_layers[-1].bias, 1e-2 * unscaled.fc_layers[-1].bias)
    torch.testing.assert_close(policy.fc_layers[0].weight, unscaled.fc_layers[0].weight)
    # Forward by hand: BatchNorm (batch statistics in train mode) -> Linear/ReLU x3 -> Linear.
    x = torch.randn(32, 10) * 5 + 3
    policy.train()
    out = (x - x.mean(0)) / torch.sqrt(x.var(0, unbiased=False) + 1e-5)
    for layer in policy.fc_layers[:-1]:
        out = torch.relu(layer(out))
    torch.testing.assert_close(policy(x), policy.fc_layers[-1](out))


def test_mlp2_tanh_is_r3m_and_eval_is_deterministic():
    policy = make_policy("mlp2_tanh", input_dim=6, action_dim=9)
    assert [(l.in_features, l.out_features) for l in policy.fc_layers] == [(6, 256), (256, 256), (256, 9)]
    assert policy.nonlinearity is torch.tanh
    policy.train()
    policy(torch.randn(64, 6))  # update running statistics
    policy.eval()
    x = torch.randn(5, 6)
    torch.testing.assert_close(policy(x), policy(x), rtol=0, atol=0)
    torch.testing.assert_close(policy(x[:1]), policy(x)[:1])  # eval: running stats, rows independent


def test_unknown_policy_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown policy 'mlp9'.*mlp2_tanh"):
        make_policy("mlp9", 3, 2)
