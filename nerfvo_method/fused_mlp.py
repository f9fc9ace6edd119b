"""`CPUMLP`: nerfstudio's torch `MLP` (same `layers`, so checkpoints load either way) that renders faster on the CPU.

Without autograd (evaluation, the viewer, mesh export) nerfstudio's torch MLP runs, per layer, `addmm` (which first
copies the broadcast bias into the output) and then a separate ReLU: at nerfacto's widths (16-64) these are passes
over memory that cost more than the GEMM. Here each hidden layer is one oneDNN GEMM with the bias and ReLU fused
(`torch.ops.mkldnn._linear_pointwise`), and the rows go through all layers in cache-sized tiles. Measured on the
demo run (CPU profile, 320x240 views, alternating in one process): 1.41 -> 1.32 s and 1.80 -> 1.58 s per view;
`nerfvo-eval`'s 125 views 184 -> 172 s.
With autograd on (training) it is nerfstudio's code: a fused forward with a hand-written backward measured no faster
(0.103 against 0.100 s per training iteration, CPU profile, 1024 rays), as the backward passes dominate.
"""

from __future__ import annotations

import functools
from typing import Optional

import torch
from jaxtyping import Float
from nerfstudio.field_components.mlp import MLP
from torch import Tensor, nn

TILE_ROWS = 8192
"""Rows per tile: a tile's hidden activations (8192 x 64 floats, 2 MiB) stay in the core's cache through the layers."""


@functools.lru_cache(maxsize=1)
def fused_linear_available() -> bool:
    """Whether this torch build has oneDNN's fused linear (`torch.ops.mkldnn._linear_pointwise`) and it is exact."""
    try:
        if not torch.backends.mkldnn.is_available():
            return False
        x, w, b = torch.ones(2, 3), torch.ones(4, 3), torch.tensor([0.0, -5.0, 1.0, 0.0])
        out = torch.ops.mkldnn._linear_pointwise(x, w, b, "relu", [], "")
        return bool(torch.equal(out, torch.tensor([[3.0, 0.0, 4.0, 3.0]] * 2)))
    except (AttributeError, RuntimeError):
        return False


def linear_relu_reference(x: Float[Tensor, "n i"], weight: Float[Tensor, "o i"], bias: Float[Tensor, "o"]
                          ) -> Float[Tensor, "n o"]:
    """The slow reference: relu(x W^T + b), as nerfstudio computes a hidden layer."""
    return torch.relu(torch.nn.functional.linear(x, weight, bias))


def linear_relu(x: Float[Tensor, "n i"], weight: Float[Tensor, "o i"], bias: Float[Tensor, "o"]) -> Float[Tensor, "n o"]:
    """relu(x W^T + b) as one fused oneDNN GEMM: CPU, float32, no autograd; `linear_relu_reference` otherwise."""
    if (torch.is_grad_enabled() or x.device.type != "cpu" or x.dtype != torch.float32
            or weight.dtype != torch.float32 or x.shape[0] == 0 or not fused_linear_available()):
        return linear_relu_reference(x, weight, bias)
    return torch.ops.mkldnn._linear_pointwise(x.contiguous(), weight, bias, "relu", [], "")


class CPUMLP(MLP):
    """nerfstudio's `MLP`; on the CPU without autograd its ReLU hidden layers use `linear_relu`, tile by tile (the
    output layer and its activation stay nerfstudio's). tcnn, where nerfstudio built it, is untouched."""

    def pytorch_fwd(self, in_tensor: Float[Tensor, "*bs in_dim"]) -> Float[Tensor, "*bs out_dim"]:
        if (torch.is_grad_enabled() or in_tensor.device.type != "cpu" or not isinstance(self.activation, nn.ReLU)
                or not fused_linear_available()):
            return super().pytorch_fwd(in_tensor)
        batch = in_tensor.shape[:-1]
        flat = in_tensor.reshape(-1, in_tensor.shape[-1])
        out = flat.new_empty(flat.shape[0], self.out_dim)
        for start in range(0, flat.shape[0], TILE_ROWS):
            out[start : start + TILE_ROWS] = self._layers(flat[start : start + TILE_ROWS])
        if self.out_activation is not None:
            out = self.out_activation(out)
        return out.reshape(*batch, self.out_dim)

    def _layers(self, flat: Float[Tensor, "n in_dim"]) -> Float[Tensor, "n out_dim"]:
        return run_layers(self, flat, skip_input=flat)


def run_layers(mlp: MLP, x: Float[Tensor, "n i"], start: int = 0, skip_input: Optional[Tensor] = None
               ) -> Float[Tensor, "n out_dim"]:
    """`x`, the input of `mlp.layers[start]`, through that layer and the rest: each hidden layer by `linear_relu`, the
    output layer as it is (no output activation); a skip connection concatenates `skip_input`, the MLP's input."""
    last = len(mlp.layers) - 1
    for i in range(start, len(mlp.layers)):
        layer = mlp.layers[i]
        if i in mlp._skip_connections:
            x = torch.cat([skip_input, x], -1)
        x = linear_relu(x, layer.weight, layer.bias) if i < last else layer(x)
    return x
