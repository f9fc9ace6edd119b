from __future__ import annotations

import torch

from nerfvo_method.losses import depth_kl_loss, normal_consistency_loss


def _ray(depths, peak):
    starts = torch.tensor(depths[:-1]).reshape(1, -1, 1)
    ends = torch.tensor(depths[1:]).reshape(1, -1, 1)
    w = torch.full_like(starts, 1e-3)
    w[0, peak] = 1.0
    return w, starts, ends


def test_depth_loss_is_lowest_when_the_weight_sits_at_the_target():
    depths = [float(x) for x in torch.linspace(0.5, 2.5, 41)]
    target = torch.tensor([[1.5]])
    mask = torch.tensor([[True]])
    at = depth_kl_loss(*_ray(depths, 20), target, mask, sigma=1e-3)
    away = depth_kl_loss(*_ray(depths, 5), target, mask, sigma=1e-3)
    assert at < away


def test_depth_loss_averages_over_depth_rays_only():
    depths = [float(x) for x in torch.linspace(0.5, 2.5, 41)]
    w, s, e = _ray(depths, 5)
    W, S, E = w.repeat(4, 1, 1), s.repeat(4, 1, 1), e.repeat(4, 1, 1)
    target = torch.full((4, 1), 1.5)
    one = depth_kl_loss(w, s, e, target[:1], torch.tensor([[True]]), 1e-3)
    # Three of four rays carry no depth: the loss must not shrink by four (nerfstudio's ds_nerf_depth_loss would).
    mixed = depth_kl_loss(W, S, E, target, torch.tensor([[True], [False], [False], [False]]), 1e-3)
    assert torch.allclose(one, mixed)
    assert depth_kl_loss(W, S, E, target, torch.zeros(4, 1, dtype=torch.bool), 1e-3) == 0


def test_normal_loss_zero_for_equal_and_maximal_for_opposite():
    n = torch.nn.functional.normalize(torch.randn(10, 3), dim=-1)
    mask = torch.ones(10, 1, dtype=torch.bool)
    assert normal_consistency_loss(n, n, mask) < 1e-6
    opposite = normal_consistency_loss(n, -n, mask)
    assert opposite > 2.0  # 1 - cos = 2, plus the L1 distance
    partial = normal_consistency_loss(n, -n, torch.zeros(10, 1, dtype=torch.bool))
    assert partial == 0


def test_unshade_is_the_exact_inverse_of_nerfstudios_normals_shader():
    from nerfstudio.model_components.shaders import NormalsShader

    from nerfvo_method.model import unshade_normals

    n = torch.nn.functional.normalize(torch.randn(100, 3), dim=-1)
    back = unshade_normals(NormalsShader()(n))
    assert torch.allclose(back, n, atol=1e-6)
    assert back.min() < 0  # in [-1, 1], not the shaded [0, 1]


def test_depth_loss_over_levels_side_by_side_is_the_sum_of_the_levels():
    """The model evaluates the proposal levels' and the field's samples in one call (concatenated along the samples):
    the same as one call per level, summed."""
    g = torch.Generator().manual_seed(0)
    levels = []
    for samples in (48, 32, 16):
        edges = torch.sort(torch.rand(6, samples + 1, 1, generator=g) * 3 + 0.5, dim=1).values
        levels.append((torch.rand(6, samples, 1, generator=g), edges[:, :-1], edges[:, 1:]))
    target = torch.rand(6, 1, generator=g) * 2 + 1
    mask = torch.tensor([[True], [False], [True], [True], [False], [True]])
    separate = sum(depth_kl_loss(w, s, e, target, mask, 0.05) for w, s, e in levels)
    together = depth_kl_loss(*(torch.cat(parts, dim=1) for parts in zip(*levels)), target, mask, 0.05)
    assert torch.allclose(separate, together, rtol=1e-6)


def test_the_losses_equal_the_papers_formulas_on_the_masked_rays():
    """nerfstudio's DS-NeRF and MonoSDF losses on the masked rays give the written-out formulas' values."""
    g = torch.Generator().manual_seed(1)
    edges = torch.sort(torch.rand(8, 25, 1, generator=g) * 3 + 0.5, dim=1).values
    starts, ends = edges[:, :-1], edges[:, 1:]
    weights = torch.rand(8, 24, 1, generator=g)
    target = torch.rand(8, 1, generator=g) * 2 + 1
    mask = torch.rand(8, 1, generator=g) > 0.4
    sigma = 0.01
    steps = (starts + ends) / 2
    per_ray = (-torch.log(weights + 1e-7) * torch.exp(-((steps - target[:, None]) ** 2) / (2 * sigma))
               * (ends - starts)).sum(-2)
    assert torch.allclose(depth_kl_loss(weights, starts, ends, target, mask, sigma), per_ray[mask].mean())
    rendered, prior = torch.randn(8, 3, generator=g), torch.randn(8, 3, generator=g)
    n = torch.nn.functional.normalize(rendered[mask[:, 0]], dim=-1)
    p = torch.nn.functional.normalize(prior[mask[:, 0]], dim=-1)
    expected = ((n - p).abs().sum(-1) + 1 - (n * p).sum(-1)).mean()
    assert torch.allclose(normal_consistency_loss(rendered, prior, mask), expected)
