"""NeRF-VO's extra losses: nerfstudio's DS-NeRF depth loss and MonoSDF normal loss, evaluated on the rays that
carry a prior (nerfstudio's average over every ray of the batch)."""

from __future__ import annotations

from jaxtyping import Bool, Float
from nerfstudio.model_components.losses import ds_nerf_depth_loss, monosdf_normal_loss
from torch import Tensor


def depth_kl_loss(
    weights: Float[Tensor, "R S 1"],
    starts: Float[Tensor, "R S 1"],
    ends: Float[Tensor, "R S 1"],
    target_distance: Float[Tensor, "R 1"],
    mask: Bool[Tensor, "R 1"],
    sigma: float,
) -> Float[Tensor, ""]:
    """DS-NeRF's KL depth loss, sum_s -log(w_s) exp(-(t_s - D)^2 / (2 sigma)) dt_s, averaged over the rays that carry
    a depth (mask). sigma is a variance; D and t are distances along the ray."""
    m = mask[:, 0]
    if not m.any():
        return weights.sum() * 0.0
    return ds_nerf_depth_loss(weights[m], target_distance[m], ((starts + ends) / 2)[m], (ends - starts)[m], sigma)


def normal_consistency_loss(
    rendered: Float[Tensor, "R 3"], prior: Float[Tensor, "R 3"], mask: Bool[Tensor, "R 1"]
) -> Float[Tensor, ""]:
    """MonoSDF's normal loss, |n - n_prior|_1 + (1 - n . n_prior), both normals in the same (world) frame, in [-1, 1];
    averaged over the masked rays."""
    m = mask[:, 0]
    if not m.any():
        return rendered.sum() * 0.0
    return monosdf_normal_loss(rendered[m], prior[m])
