"""The radiance field: nerfacto's field, whose density-gradient normals the normal loss can train through."""

from __future__ import annotations

from typing import Dict, Optional

import torch
from jaxtyping import Float
from nerfstudio.cameras.rays import RaySamples
from nerfstudio.field_components.embedding import Embedding
from nerfstudio.field_components.field_heads import FieldHeadNames
from nerfstudio.field_components.mlp import MLP
from nerfstudio.fields.base_field import get_normalized_directions
from nerfstudio.fields.nerfacto_field import NerfactoField
from torch import Tensor, nn

from nerfvo_method.fused_mlp import run_layers
from nerfvo_method.hashgrid.function import positions_gradient_only


class SlotEmbedding(Embedding):
    """nerfstudio's appearance embedding, one row per keyframe slot, whose mean (the appearance of a render: nerfacto's
    `use_average_appearance_embedding`) is over the first `filled` rows, the slots that keyframes have filled (all
    rows while `filled` is 0, nerfacto's mean). The store has a slot for every frame of the sequence and keyframes
    fill a tenth of them or fewer; the others keep their random initial rows, which made up most of nerfacto's mean
    (274 of the 300 rows on a 26-keyframe room). `filled` is in the checkpoint, so a replayed run renders with it."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__(in_dim, out_dim)
        self.register_buffer("filled", torch.zeros((), dtype=torch.long))

    def mean(self, dim=0):
        filled = int(self.filled)
        if dim != 0 or not 0 < filled <= self.in_dim:
            return super().mean(dim)
        return self.embedding.weight[:filled].mean(dim=0)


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
    run's 320x240 views (CPU profile, no normals asked): the MLP was 0.26 s of a 1.5 s render.

    A render (no autograd, not training) computes the colour head's first layer by parts (`_render_rgb`): nerfacto
    concatenates, for every sample, the direction's spherical harmonics, the density embedding and the appearance
    embedding (the same average for every sample of a render) and multiplies the whole by the layer's weights; the
    direction's part is one per ray (the samples of a ray share its direction) and the appearance's one per render, so
    only the density embedding's is per sample. The same colours to float rounding (`_render_rgb_reference` is
    nerfacto's way)."""

    differentiable_normals: bool = False
    normal_num_rays: int = 0
    density_normals_trained: bool = True
    predicted_normals_trained: bool = True

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.embedding_appearance is not None:  # the same rows (and random stream) as nerfacto's, a slot mean
            nerfacto_rows = self.embedding_appearance
            with torch.random.fork_rng(devices=[]):
                self.embedding_appearance = SlotEmbedding(nerfacto_rows.in_dim, nerfacto_rows.out_dim)
            with torch.no_grad():
                self.embedding_appearance.embedding.weight.copy_(nerfacto_rows.embedding.weight)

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

    def get_outputs(self, ray_samples: RaySamples, density_embedding: Optional[Tensor] = None
                    ) -> Dict[FieldHeadNames, Tensor]:
        if not self._renders_rgb_by_parts(ray_samples):
            return super().get_outputs(ray_samples, density_embedding)
        return {FieldHeadNames.RGB: self._render_rgb(ray_samples, density_embedding)}

    def _renders_rgb_by_parts(self, ray_samples: RaySamples) -> bool:
        """Whether nerfacto's get_outputs would compute the colour alone, without autograd, from samples (R, S) whose
        rays each share one direction, through a torch MLP of ReLU layers."""
        head = self.mlp_head
        return (not self.training and not torch.is_grad_enabled() and not self.use_pred_normals
                and not self.use_semantics and len(ray_samples.shape) == 2 and isinstance(head, MLP)
                and head.tcnn_encoding is None and not head._skip_connections and isinstance(head.activation, nn.ReLU)
                and len(head.layers) >= 2)

    def _appearance(self) -> Optional[Float[Tensor, "a"]]:
        """The appearance embedding of a render, as nerfacto's get_outputs: the average (of the filled slots), or
        zeros."""
        if self.embedding_appearance is None:
            return None
        if self.use_average_appearance_embedding:
            return self.embedding_appearance.mean(dim=0)
        return torch.zeros(self.appearance_embedding_dim, device=self.embedding_appearance.embedding.weight.device)

    def _render_rgb(self, ray_samples: RaySamples, density_embedding: Tensor) -> Float[Tensor, "r s 3"]:
        rays, samples = ray_samples.shape
        head = self.mlp_head
        first = head.layers[0]
        directions = get_normalized_directions(ray_samples.frustums.directions[:, 0])  # (R, 3): one per ray
        d = self.direction_encoding(directions)  # (R, D)
        D, G = d.shape[-1], self.geo_feat_dim
        bias = first.bias
        appearance = self._appearance()
        if appearance is not None:
            bias = bias + first.weight[:, D + G :] @ appearance  # (H,): one per render
        per_ray = torch.nn.functional.linear(d, first.weight[:, :D], bias)  # (R, H)
        geo = density_embedding.reshape(rays, samples, G)
        x = torch.relu(torch.nn.functional.linear(geo, first.weight[:, D : D + G]) + per_ray[:, None])  # (R, S, H)
        x = run_layers(head, x.reshape(rays * samples, -1), start=1)
        if head.out_activation is not None:
            x = head.out_activation(x)
        return x.reshape(rays, samples, -1).to(ray_samples.frustums.directions)

    def _render_rgb_reference(self, ray_samples: RaySamples, density_embedding: Tensor) -> Float[Tensor, "r s 3"]:
        """The slow reference: nerfacto's colour."""
        return super().get_outputs(ray_samples, density_embedding)[FieldHeadNames.RGB]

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
