"""The radiance field: nerfacto's field, whose density-gradient normals the normal loss can train through."""

from __future__ import annotations

from typing import Dict

import torch
from jaxtyping import Float
from nerfstudio.cameras.rays import RaySamples
from nerfstudio.field_components.field_heads import FieldHeadNames
from nerfstudio.fields.nerfacto_field import NerfactoField
from torch import Tensor

from nerfvo_method.hashgrid.function import positions_gradient_only


class NerfVOField(NerfactoField):
    """nerfacto's field (hash grid, density and colour MLPs, appearance embedding per keyframe slot); its hash grids are
    `CPUHashEncoding` when the model builds it (see `NerfVOModel.populate_modules`).

    `get_normals` gives nerfstudio's normals: the negative normalised density gradient, in the NeRF's world frame, in
    [-1, 1]. nerfstudio computes them without a graph, so a loss on them would reach the field only through the
    rendering weights; with `differentiable_normals` (set by the model while the normal loss is on) and in training,
    they keep their graph (second order through the hash grid and the MLP), as MonoSDF's loss needs.

    With `normal_num_rays` > 0 (set by the model), training computes the density-gradient and the predicted normals
    of the first that many rays only (the datamanager puts the rays with a prior normal first); the other rays'
    normals, predicted and computed, face the camera (minus the ray direction), which makes nerfacto's orientation and
    predicted-normal losses exactly zero on them, and the model rescales those two losses to the means over the first
    rays."""

    differentiable_normals: bool = False
    normal_num_rays: int = 0

    def forward(self, ray_samples: RaySamples, compute_normals: bool = False) -> Dict[FieldHeadNames, Tensor]:
        # ray_samples: (R, S)
        if not compute_normals:
            return self._forward_without_normals(ray_samples)
        k = self.normal_num_rays
        if not (self.training and 0 < k < ray_samples.shape[0] and self.use_pred_normals):
            return super().forward(ray_samples, compute_normals=True)
        with_normals = super().forward(ray_samples[:k], compute_normals=True)
        rest = ray_samples[k:]
        without = self._forward_without_normals(rest)
        # Stand-in: a surface facing the camera, for which both of nerfacto's normal losses are exactly zero.
        facing = -rest.frustums.directions.detach()
        without[FieldHeadNames.NORMALS] = without[FieldHeadNames.PRED_NORMALS] = facing
        return {name: torch.cat([with_normals[name], without[name]]) for name in with_normals}

    def _forward_without_normals(self, ray_samples: RaySamples) -> Dict[FieldHeadNames, Tensor]:
        """nerfacto's forward without the predicted-normal MLP, whose output nerfacto reads only when it also asks
        for the density-gradient normals (`compute_normals`, = `predict_normals`); nerfacto's field runs the MLP on
        every sample whenever it was built with it. Measured on a finished run's 320x240 views (CPU profile, no
        normals asked): 0.26 s of a 1.5 s render."""
        if not self.use_pred_normals:
            return super().forward(ray_samples, compute_normals=False)
        self.use_pred_normals = False  # nerfacto's get_outputs reads it per call
        try:
            return super().forward(ray_samples, compute_normals=False)
        finally:
            self.use_pred_normals = True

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
