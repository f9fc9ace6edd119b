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

    With `normal_num_rays` > 0 (set by the model), training computes the density-gradient normals of the first that
    many rays only (the datamanager puts the rays with a prior normal first); the other rays' normals face the camera
    (minus the ray direction), which makes nerfacto's orientation and predicted-normal losses exactly zero on them,
    and the model rescales those two losses to the means over the first rays. With `density_normals_trained` False
    (no loss reads them, set by the model) training computes no ray's.

    nerfacto runs its predicted-normal MLP on every sample whenever it was built with normals, though it reads the
    output only when it also asks for the density-gradient normals (`compute_normals`). Here the MLP runs only then,
    and only with `predicted_normals_trained` (set by the model: nerfacto's predicted-normal loss is on, which NeRF-VO's
    loss is not); otherwise the predicted normals are the density-gradient ones, detached. Measured on a finished
    run's 320x240 views (CPU profile, no normals asked): the MLP was 0.26 s of a 1.5 s render."""

    differentiable_normals: bool = False
    normal_num_rays: int = 0
    density_normals_trained: bool = True
    predicted_normals_trained: bool = True

    def forward(self, ray_samples: RaySamples, compute_normals: bool = False) -> Dict[FieldHeadNames, Tensor]:
        # ray_samples: (R, S)
        if not compute_normals:
            return self._outputs(ray_samples, normals=False)
        rays = ray_samples.shape[0]
        k = rays
        if self.training:
            k = self.normal_num_rays if 0 < self.normal_num_rays < rays else rays
            k = k if self.density_normals_trained else 0
        if k == rays:
            return self._outputs(ray_samples, normals=True)
        rest = ray_samples[k:]
        without = self._outputs(rest, normals=False)
        # Stand-in: a surface facing the camera, for which both of nerfacto's normal losses are exactly zero.
        facing = -rest.frustums.directions.detach()
        without[FieldHeadNames.NORMALS] = without[FieldHeadNames.PRED_NORMALS] = facing
        if k == 0:
            return without
        with_normals = self._outputs(ray_samples[:k], normals=True)
        return {name: torch.cat([with_normals[name], without[name]]) for name in with_normals}

    def _outputs(self, ray_samples: RaySamples, normals: bool) -> Dict[FieldHeadNames, Tensor]:
        """nerfacto's forward, its predicted-normal MLP run only where its output is read and trained."""
        built = self.use_pred_normals
        self.use_pred_normals = built and normals and self.predicted_normals_trained  # nerfacto reads it per call
        try:
            outputs = super().forward(ray_samples, compute_normals=normals)
        finally:
            self.use_pred_normals = built
        if built and normals and not self.predicted_normals_trained:
            outputs[FieldHeadNames.PRED_NORMALS] = outputs[FieldHeadNames.NORMALS].detach()
        return outputs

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
