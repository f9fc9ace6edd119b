"""Coarse-to-fine hash grid levels for the joint pose optimisation: BARF's frequency annealing (Lin et al., ICCV 2021,
eq. 14) applied to the levels of a multi-resolution hash grid, as for hash encodings in Heo et al. (ICML 2023).

While the fine levels are off, the field is smooth, so a pose error shows as a smooth misfit whose gradient points
the pose towards the fit, rather than being absorbed by fine detail placed where the wrong pose put it. The levels
come in one after the other over a span of training iterations; after it the field is nerfacto's.

The weighting is a forward hook on the hash encoding (nerfstudio's `HashEncoding` or `CPUHashEncoding`, whose output is
level-major: the features of level 0, then of level 1, ...), so it needs the encoding as its own module: the torch
path, not tcnn's fused network with its encoding."""

from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from jaxtyping import Float
from torch import Tensor, nn


def level_weights(alpha: float, num_levels: int) -> Float[Tensor, "num_levels"]:
    """BARF's window: level l gets (1 - cos(pi * clamp(alpha - l, 0, 1))) / 2, so levels below floor(alpha) are on,
    the next one is fading in, and the rest are off; alpha >= num_levels turns every level on."""
    t = (alpha - torch.arange(num_levels, dtype=torch.float32)).clamp(0.0, 1.0)
    return (1.0 - torch.cos(math.pi * t)) / 2.0


def alpha_at(step: int, span: Tuple[int, int], num_levels: int, start_levels: float) -> float:
    """BARF's alpha at a training step: `start_levels` up to `span[0]`, rising linearly to `num_levels` at `span[1]`;
    `num_levels` (every level on) for an empty span."""
    begin, end = span
    if end <= begin:
        return float(num_levels)
    progress = min(max((step - begin) / (end - begin), 0.0), 1.0)
    return start_levels + progress * (num_levels - start_levels)


class LevelWeighting:
    """A forward hook that multiplies a hash encoding's output, (..., num_levels * features_per_level), by per-level
    weights; it leaves the output alone while every weight is 1 (after the span, and before the first `set_alpha`)."""

    def __init__(self, encoding: nn.Module) -> None:
        self.num_levels = int(encoding.num_levels)
        self.features_per_level = int(encoding.features_per_level)
        self.weights: Optional[Tensor] = None  # (num_levels * features_per_level,) or None: every level on
        self.handle = encoding.register_forward_hook(self)

    def set_alpha(self, alpha: float) -> None:
        weights = level_weights(alpha, self.num_levels)
        self.weights = None if bool((weights == 1).all()) else weights.repeat_interleave(self.features_per_level)

    def __call__(self, module: nn.Module, inputs, output: Tensor) -> Tensor:
        if self.weights is None:
            return output
        return output * self.weights.to(device=output.device, dtype=output.dtype)


def field_hash_encoding(field: nn.Module) -> nn.Module:
    """The hash encoding of nerfacto's field (`mlp_base`, an encoding followed by an MLP on the torch path), with a
    clear error where tcnn fused the two (the CUDA build with tiny-cuda-nn)."""
    model = getattr(getattr(field, "mlp_base", None), "model", None)
    if isinstance(model, nn.Sequential) and hasattr(model[0], "num_levels") and hasattr(model[0], "features_per_level"):
        return model[0]
    raise ValueError(
        "coarse_to_fine_iters needs the field's hash encoding as a torch module, but this field's mlp_base is "
        f"{type(model).__name__} (tiny-cuda-nn fuses the encoding into the network); train with "
        "--pipeline.model.implementation torch, or leave coarse_to_fine_iters at (0, 0)"
    )
