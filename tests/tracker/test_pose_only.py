"""The newest frame's placement (`tracker.pose_only`) against bundle adjustment on the same pose-only problem."""

from __future__ import annotations

import numpy as np
import torch

from tracker.bundle_adjustment import BAProblem, bundle_adjust
from tracker.lie import inverse, se3_exp
from tracker.pose_only import homogeneous_points, place_pose
from tracker.projective import transfer


def _problem(seed: int, E: int = 300):
    """Fixed source cameras and patches seen in one new camera (cam_from_world), targets with noise, a tenth of
    them far off (Huber), some points behind the new camera and some at infinity (d = 0)."""
    g = torch.Generator().manual_seed(seed)
    D = torch.float64
    K = torch.tensor([250.0, 255.0, 160.0, 120.0], dtype=D)
    F = 5
    sources = se3_exp(torch.randn(F, 6, generator=g, dtype=D) * 0.05)
    new = se3_exp(torch.tensor([[0.3, 0.0, 0.0, 0.0, 0.02, 0.0]], dtype=D))[0]
    frame = torch.randint(0, F, (E,), generator=g)
    uv = torch.rand(E, 2, generator=g, dtype=D) * torch.tensor([300.0, 220.0], dtype=D) + 10
    inv_depth = 1.0 / (1.0 + 3.0 * torch.rand(E, generator=g, dtype=D))
    inv_depth[:10] = 0.0  # at infinity
    inv_depth[10:20] = 5.0  # 20 cm away: behind or beside the moved camera for some
    target, _, _ = transfer(sources[frame], new.expand(E, 4, 4), uv, inv_depth, K)
    target = target + torch.randn(E, 2, generator=g, dtype=D) * 0.3
    target[::10] += 25.0
    weight = torch.rand(E, 2, generator=g, dtype=D)
    start = se3_exp(torch.tensor([[0.01, -0.02, 0.015, 0.01, -0.005, 0.008]], dtype=D))[0] @ new
    return K, sources, frame, uv, inv_depth, target, weight, start


def test_placing_the_newest_pose_equals_bundle_adjustment_of_that_pose_alone():
    for seed in range(3):
        K, sources, frame, uv, inv_depth, target, weight, start = _problem(seed)
        F, E = len(sources), len(uv)
        # The reference: the window's bundle adjustment with the new camera (frame F) the only free variable.
        problem = BAProblem(K, uv, frame, torch.arange(E), torch.full((E,), F), target, weight,
                            pose_free=torch.arange(F + 1) == F, depth_free=torch.zeros(E, dtype=torch.bool))
        poses = torch.cat([sources, start[None]])
        expected, _, _ = bundle_adjust(problem, poses, inv_depth, iterations=3, huber=1.0, ep=1.0)
        points = homogeneous_points(inverse(sources).numpy()[frame.numpy()], uv.numpy(), inv_depth.numpy(), K.numpy())
        placed = place_pose(start.numpy(), points, target.numpy(), weight.numpy(), K.numpy(), 3, huber=1.0, ep=1.0)
        assert np.abs(placed - expected[F].numpy()).max() < 1e-10
        assert np.abs(placed - start.numpy()).max() > 1e-3  # it moved


def test_homogeneous_points_reproject_to_their_patch_centres():
    K, sources, frame, uv, inv_depth, *_ = _problem(0, E=50)
    points = homogeneous_points(inverse(sources).numpy()[frame.numpy()], uv.numpy(), inv_depth.numpy(), K.numpy())
    in_source = np.einsum("eab,eb->ea", sources.numpy()[frame.numpy()][:, :3], points)  # (E, 3): the ray times 1
    fx, fy, cx, cy = K.numpy()
    assert np.allclose(in_source[:, 0] / in_source[:, 2] * fx + cx, uv.numpy()[:, 0], atol=1e-9)
    assert np.allclose(in_source[:, 1] / in_source[:, 2] * fy + cy, uv.numpy()[:, 1], atol=1e-9)
