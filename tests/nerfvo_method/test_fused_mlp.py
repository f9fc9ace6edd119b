"""`CPUMLP` renders what nerfstudio's torch MLP renders, from the same parameters."""

from __future__ import annotations

import pytest
import torch
from nerfstudio.field_components.mlp import MLP
from torch import nn

from nerfvo_method import fused_mlp
from nerfvo_method.fused_mlp import CPUMLP, fused_linear_available, linear_relu, linear_relu_reference


@pytest.mark.parametrize("layers, skips, out_activation", [(1, None, None), (2, None, None), (3, None, nn.Sigmoid()),
                                                          (4, (2,), None)])
def test_cpu_mlp_matches_nerfstudio_mlp_from_the_same_state_dict(layers, skips, out_activation):
    torch.manual_seed(0)
    kwargs = dict(in_dim=21, num_layers=layers, layer_width=32, out_dim=7, skip_connections=skips,
                  activation=nn.ReLU(), out_activation=out_activation, implementation="torch")
    theirs, ours = MLP(**kwargs), CPUMLP(**kwargs)
    ours.load_state_dict(theirs.state_dict())  # same parameter names: checkpoints load either way
    x = torch.randn(3, fused_mlp.TILE_ROWS + 100, 21)  # more than two tiles, the last one short
    with torch.no_grad():
        torch.testing.assert_close(ours(x), theirs(x), rtol=1e-5, atol=1e-5)
    # with autograd it is nerfstudio's own path: the same values and gradients
    x.requires_grad_(True)
    (g_theirs,) = torch.autograd.grad(theirs(x).square().sum(), x)
    (g_ours,) = torch.autograd.grad(ours(x).square().sum(), x)
    torch.testing.assert_close(g_ours, g_theirs)


def test_fused_linear_relu_matches_its_reference():
    torch.manual_seed(1)
    x, w, b = torch.randn(500, 16), torch.randn(24, 16), torch.randn(24)
    with torch.no_grad():
        out = linear_relu(x, w, b)
    torch.testing.assert_close(out, linear_relu_reference(x, w, b), rtol=1e-5, atol=1e-5)
    assert (out == 0).any() and (out > 0).any()
    if torch.backends.mkldnn.is_available():
        assert fused_linear_available()
