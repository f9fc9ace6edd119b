"""The radiance field: nerfacto's field, whose density-gradient normals the normal loss can train through."""

from __future__ import annotations

import torch
from jaxtyping import Float
from nerfstudio.fields.nerfacto_field import NerfactoField
from torch import Tensor

from nerfvo_method.hashgrid.function import positions_gradient_only


class NerfVOField(NerfactoField):
    """nerfacto's field (hash grid, density and colour MLPs, appearance embedding per keyframe slot); its hash grids are
    `CPUHashEncoding` when the model builds it (see `NerfVOModel.populate_modules`).

    `get_normals` gives nerfstudio's normals: the negative normalised density gradient, in the NeRF's world frame, in
    [-1, 1]. nerfstudio computes them without a graph, so a loss on them would reach the field only through the
    rendering weights; with `differentiable_normals` (set by the model while the normal loss is on) and in training,
    they keep their graph (second order through the hash grid and the MLP), as MonoSDF's loss needs."""

    differentiable_normals: bool = False

    def get_normals(self) -> Float[Tensor, "*batch 3"]:
        # The gradient asked for is the positions' only: tell the C++ hash grid not to build the table's.
        with positions_gradient_only():
            if not (self.training and self.differentiable_normals and torch.is_grad_enabled()):
                return super().get_normals()
            density = self._density_before_activation
            (gradient,) = torch.autograd.grad(
                density, self._sample_locations, grad_outputs=torch.ones_like(density), create_graph=True
            )
        return -torch.nn.functional.normalize(gradient, dim=-1)
