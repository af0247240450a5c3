"""The reference BatchNorm MLP and the R3M variant."""

import pytest
import torch
from torch import nn

from eval.policy import BatchNormMLP, make_policy


class _MjrlFCNetworkWithBatchNorm(nn.Module):
    """mjrl's FCNetworkWithBatchNorm as published (registration order kept), for the comparison below."""

    def __init__(self, obs_dim, act_dim, hidden_sizes=(64, 64), nonlinearity="relu", dropout=0):
        super().__init__()
        self.layer_sizes = (obs_dim,) + hidden_sizes + (act_dim,)
        self.fc_layers = nn.ModuleList([nn.Linear(self.layer_sizes[i], self.layer_sizes[i + 1])
                                        for i in range(len(self.layer_sizes) - 1)])
        self.nonlinearity = torch.relu if nonlinearity == "relu" else torch.tanh
        self.input_batchnorm = nn.BatchNorm1d(num_features=obs_dim)
        self.dropout = nn.Dropout(dropout)


def test_mlp3_relu_matches_the_reference_layout():
    torch.manual_seed(0)
    policy = make_policy("mlp3_relu", input_dim=10, action_dim=4)
    assert isinstance(policy.input_batchnorm, nn.BatchNorm1d) and policy.input_batchnorm.num_features == 10
    assert [(l.in_features, l.out_features) for l in policy.fc_layers] == [(10, 256), (256, 256), (256, 256), (256, 4)]
    assert policy.nonlinearity is torch.relu
    # Forward by hand: BatchNorm (batch statistics in train mode, affine) -> Linear/ReLU x3 -> Linear.
    x = torch.randn(32, 10) * 5 + 3
    policy.train()
    bn = policy.input_batchnorm
    out = (x - x.mean(0)) / torch.sqrt(x.var(0, unbiased=False) + 1e-5) * bn.weight + bn.bias
    for layer in policy.fc_layers[:-1]:
        out = torch.relu(layer(out))
    torch.testing.assert_close(policy(x), policy.fc_layers[-1](out))


def test_mlp3_relu_small_init_is_mjrls_parameters_minus_two():
    """mjrl BatchNormMLP: `for param in list(self.model.parameters())[-2:]: param.data = 1e-2 * param.data`;
    by registration order those are input_batchnorm.weight / .bias, so the Linear layers keep PyTorch's init."""
    torch.manual_seed(0)
    reference = _MjrlFCNetworkWithBatchNorm(10, 4, (256, 256, 256), "relu")
    for param in list(reference.parameters())[-2:]:
        param.data = 1e-2 * param.data
    torch.manual_seed(0)
    policy = make_policy("mlp3_relu", input_dim=10, action_dim=4)
    assert list(policy.state_dict()) == list(reference.state_dict())
    for name, tensor in reference.state_dict().items():
        torch.testing.assert_close(policy.state_dict()[name], tensor, rtol=0, atol=0, msg=name)
    torch.testing.assert_close(policy.input_batchnorm.weight, torch.full((10,), 1e-2))
    torch.testing.assert_close(policy.input_batchnorm.bias, torch.zeros(10))


def test_last_linear_rule_is_r3ms_and_an_option():
    torch.manual_seed(0)
    kitchen = make_policy("mlp2_tanh", input_dim=6, action_dim=9)
    torch.manual_seed(0)
    plain = make_policy("mlp2_tanh", input_dim=6, action_dim=9, small_init="none")
    torch.testing.assert_close(kitchen.fc_layers[-1].weight, 1e-2 * plain.fc_layers[-1].weight)
    torch.testing.assert_close(kitchen.fc_layers[-1].bias, 1e-2 * plain.fc_layers[-1].bias)
    torch.testing.assert_close(kitchen.fc_layers[0].weight, plain.fc_layers[0].weight)
    torch.testing.assert_close(kitchen.input_batchnorm.weight, torch.ones(6))
    torch.manual_seed(0)
    other = make_policy("mlp3_relu", input_dim=6, action_dim=9, small_init="last_linear")
    assert other.small_init == "last_linear"
    torch.testing.assert_close(other.input_batchnorm.weight, torch.ones(6))
    with pytest.raises(ValueError, match="small_init must be one of"):
        make_policy("mlp3_relu", 6, 9, small_init="first_layer")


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
