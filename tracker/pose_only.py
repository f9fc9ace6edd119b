"""Gauss-Newton on one camera's pose from fixed points: how the tracker places each new frame before the window's
bundle adjustment (`WindowOptimisation._place_newest`).

The same damped step as `bundle_adjustment.gauss_newton_step` on a problem whose only free variable is that pose
(the reference it is tested against), the same residuals, Huber weights, validity and closed-form Jacobians, but
without the window's pair, depth and Schur bookkeeping: in numpy, a few hundred edges take a fraction of a millisecond a
step. Functional core, numpy float64, shapes in the docstrings.
"""

from __future__ import annotations

import numpy as np
import torch

from tracker.bundle_adjustment import damped_solve
from tracker.lie import se3_exp
from tracker.projective import MIN_DEPTH


def homogeneous_points(world_from_cam: np.ndarray, uv: np.ndarray, inv_depth: np.ndarray,
                       intrinsics: np.ndarray) -> np.ndarray:
    """Patch centres uv (E, 2) at inverse depth (E,) in cameras world_from_cam (E, 4, 4) -> (E, 4) homogeneous world
    points (X, Y, Z, d) * (the point at depth 1 / d): finite for points at infinity (d = 0) too."""
    fx, fy, cx, cy = intrinsics
    ray = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))], -1)  # (E, 3)
    xyz = np.einsum("eab,eb->ea", world_from_cam[:, :3, :3], ray) + world_from_cam[:, :3, 3] * inv_depth[:, None]
    return np.concatenate([xyz, inv_depth[:, None]], -1)


def pose_system(cam_from_world: np.ndarray, points: np.ndarray, target: np.ndarray, weight: np.ndarray,
                intrinsics: np.ndarray, huber: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The normal equations of a left update of cam_from_world (4, 4) from homogeneous world points (E, 4) observed
    at target (E, 2) with confidence weight (E, 2): (H (6, 6), g (6,), the weighted cost sum(w r^2)). An edge counts
    where its point lies in front of the camera (Z > MIN_DEPTH * d) and its residual is finite and under 128 px."""
    fx, fy, cx, cy = intrinsics
    P = points @ cam_from_world[:3].T  # (E, 3) the point times d, in the camera
    X, Y, Z = P.T
    d = points[:, 3]
    iz = 1.0 / np.where(np.abs(Z) < 1e-6, 1e-6, Z)
    x, y = X * iz, Y * iz
    r = target - np.stack([fx * x + cx, fy * y + cy], -1)
    with np.errstate(invalid="ignore"):
        rn = np.sqrt((r * r).sum(-1))
        valid = (Z > MIN_DEPTH * d) & np.isfinite(r).all(-1) & (rn < 128.0)
    r = np.where(valid[:, None], r, 0.0)
    robust = np.where(rn <= huber, 1.0, huber / np.maximum(np.where(valid, rn, 1.0), 1e-12))
    w = np.where(valid[:, None], weight * robust[:, None], 0.0)  # (E, 2)
    cost = float((w * r * r).sum())
    zero = np.zeros_like(x)
    J = np.stack([
        np.stack([fx * d * iz, zero, -fx * x * d * iz, -fx * x * y, fx * (1 + x * x), -fx * y], -1),
        np.stack([zero, fy * d * iz, -fy * y * d * iz, -fy * (1 + y * y), fy * x * y, fy * x], -1),
    ], 1)  # (E, 2, 6)
    finite = valid & np.isfinite(J).all((1, 2))
    J = np.where(finite[:, None, None], J, 0.0)
    wJ = w[..., None] * J
    return np.einsum("eca,ecb->ab", wJ, J), np.einsum("eca,ec->a", wJ, r), cost


def place_pose(cam_from_world: np.ndarray, points: np.ndarray, target: np.ndarray, weight: np.ndarray,
               intrinsics: np.ndarray, iterations: int, huber: float, lm: float = 1e-4, ep: float = 1.0
               ) -> np.ndarray:
    """`iterations` damped Gauss-Newton steps on cam_from_world (4, 4) (see `pose_system`), solved as the window's
    (`bundle_adjustment.damped_solve`: lm times the diagonal plus ep). Returns the new cam_from_world (4, 4)."""
    pose = np.array(cam_from_world, np.float64)
    for _ in range(iterations):
        H, g, _ = pose_system(pose, points, target, weight, intrinsics, huber)
        dx = damped_solve(H, g, lm, ep)
        pose = se3_exp(torch.from_numpy(dx)[None])[0].numpy() @ pose
    return pose
