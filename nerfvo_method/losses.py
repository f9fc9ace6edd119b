"""NeRF-VO's extra losses as pure functions (shapes in the jaxtyping annotations)."""

from __future__ import annotations

import torch
from jaxtyping import Bool, Float
from torch import Tensor

EPS = 1e-7


def depth_kl_loss(
    weights: Float[Tensor, "R S 1"],
    starts: Float[Tensor, "R S 1"],
    ends: Float[Tensor, "R S 1"],
    target_distance: Float[Tensor, "R 1"],
    mask: Bool[Tensor, "R 1"],
    sigma: float,
) -> Float[Tensor, ""]:
    """DS-NeRF's KL depth loss: sum_s -log(w_s) exp(-(t_s - D)^2 / (2 sigma)) dt_s, averaged over the rays that carry
    a depth (mask), not over all rays. sigma is a variance, as in nerfstudio's `ds_nerf_depth_loss`; D and t are
    distances along the ray."""
    if not mask.any():
        return weights.sum() * 0.0
    steps = (starts + ends) / 2
    lengths = ends - starts
    per_sample = -torch.log(weights + EPS) * torch.exp(-((steps - target_distance[:, None]) ** 2) / (2 * sigma)) * lengths
    per_ray = per_sample.sum(-2)  # (R, 1)
    return per_ray[mask].mean()


def normal_consistency_loss(
    rendered: Float[Tensor, "R 3"], prior: Float[Tensor, "R 3"], mask: Bool[Tensor, "R 1"]
) -> Float[Tensor, ""]:
    """MonoSDF's normal loss: |n - n_prior|_1 + (1 - n . n_prior), both unit normals in the same (world) frame, in
    [-1, 1]; averaged over the masked rays."""
    m = mask[:, 0]
    if not m.any():
        return rendered.sum() * 0.0
    n = torch.nn.functional.normalize(rendered[m], dim=-1)
    p = torch.nn.functional.normalize(prior[m], dim=-1)
    l1 = (n - p).abs().sum(-1)
    cos = 1.0 - (n * p).sum(-1)
    return (l1 + cos).mean()
