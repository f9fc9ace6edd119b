"""The two-view start of initialisation: relative pose (essential matrix, OpenCV) and triangulated inverse depths
between the first and the last of the initial frames, so that bundle adjustment starts in the right basin.

From flat depths and zero motion, Gauss-Newton on the initial frames can settle in a local minimum: on the seed-2
benchmark room with exact correspondences it stopped at a cost of 379 (0.1 px median residual, a quarter of the
first frame's inverse depths off by over 3x), which no later iteration undid and which scaled the whole
trajectory wrongly (ATE 5.1 cm with exact correspondences; at most 0.016 cm on the other two rooms).

Also the rotation between two frames from their correspondences alone (`relative_rotation`), with which each initial
frame starts turned from the one before under fast rotation (docs/decisions.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np


@dataclass(frozen=True)
class TwoViewStart:
    last_from_first: np.ndarray
    """(4, 4) the last frame's camera from the first frame's camera; translation scaled so that the median depth of
    the triangulated points is 1"""
    inv_depth: np.ndarray
    """(N,) inverse depth of each first-frame point in that scale; NaN where it was not triangulated"""
    inliers: int


def two_view_start(uv_first: np.ndarray, uv_last: np.ndarray, intrinsics, min_points: int = 30,
                   min_parallax_deg: float = 0.25, threshold_px: float = 0.5) -> Optional[TwoViewStart]:
    """uv_first, uv_last (N, 2) pixel correspondences between the two frames, intrinsics (fx, fy, cx, cy). None where
    the geometry is degenerate: too few points, essential-matrix inliers or triangulated points in front of both
    cameras, or a median triangulation angle under `min_parallax_deg` (near-pure rotation)."""
    if len(uv_first) < min_points:
        return None
    fx, fy, cx, cy = (float(v) for v in intrinsics[:4])
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    a, b = uv_first.astype(np.float64), uv_last.astype(np.float64)
    E, mask = cv2.findEssentialMat(a, b, K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=threshold_px)
    if E is None or E.shape != (3, 3) or mask is None or int(mask.sum()) < min_points:
        return None
    # (a large distanceThresh: OpenCV's default, 50 baselines, leaves out as "at infinity" the points of a room seen
    # over the few centimetres between the initial frames)
    # recoverPose triangulates every point in the first camera's frame for the pose it picks: (4, N), homogeneous.
    inliers, R, t, mask, X = cv2.recoverPose(E, a, b, K, distanceThresh=1e3, mask=mask.copy())
    if inliers < min_points:
        return None
    X = X[:3] / X[3]
    z1 = X[2]
    z2 = (R @ X + t)[2]
    ray1, ray2 = X, X - (-R.T @ t)  # from each camera centre, in the first camera's frame
    cos = (ray1 * ray2).sum(0) / (np.linalg.norm(ray1, axis=0) * np.linalg.norm(ray2, axis=0) + 1e-12)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    good = mask.reshape(-1).astype(bool) & (z1 > 0) & (z2 > 0) & np.isfinite(z1)
    if good.sum() < min_points or np.median(angle[good]) < min_parallax_deg:
        return None
    scale = float(np.median(z1[good]))
    last_from_first = np.eye(4)
    last_from_first[:3, :3] = R
    last_from_first[:3, 3] = t.reshape(3) / scale
    inv_depth = np.where(good, scale / np.where(good, z1, 1.0), np.nan)
    return TwoViewStart(last_from_first, inv_depth, int(good.sum()))


def _rays(uv: np.ndarray, intrinsics) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) their rays in the camera's frame, z = 1."""
    fx, fy, cx, cy = (float(v) for v in intrinsics[:4])
    return np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))], axis=1)


def rotate_pixels(b_from_a: np.ndarray, uv: np.ndarray, intrinsics) -> np.ndarray:
    """(N, 2) pixels of frame a -> (N, 2) where a pure rotation b_from_a (3, 3) moves them in frame b."""
    fx, fy, cx, cy = (float(v) for v in intrinsics[:4])
    rays = _rays(uv, intrinsics) @ b_from_a.T
    return np.stack([fx * rays[:, 0] / rays[:, 2] + cx, fy * rays[:, 1] / rays[:, 2] + cy], axis=1)


def relative_rotation(uv_a: np.ndarray, uv_b: np.ndarray, weight: np.ndarray, intrinsics, min_points: int = 12,
                      rounds: int = 2) -> Optional[np.ndarray]:
    """(3, 3) b_from_a, the rotation that best maps the bearings of uv_a (N, 2) onto those of uv_b (N, 2), pixel
    correspondences between two frames with weights (N,): weighted Kabsch on unit bearings, then again without the
    correspondences whose angle is over three times the median (translation's parallax, wrong matches). None with
    fewer than `min_points` weighted correspondences."""
    good = weight > 0
    if good.sum() < min_points:
        return None

    def bearings(uv: np.ndarray) -> np.ndarray:
        rays = _rays(uv, intrinsics)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    a, b, w = bearings(uv_a.astype(np.float64)), bearings(uv_b.astype(np.float64)), weight.astype(np.float64)
    R = np.eye(3)
    for _ in range(rounds):
        if good.sum() < min_points:
            return None
        U, _, Vt = np.linalg.svd((w[good, None] * a[good]).T @ b[good])  # sum of w a b^T
        d = np.sign(np.linalg.det(Vt.T @ U.T))
        R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
        angle = np.arccos(np.clip(((a @ R.T) * b).sum(1), -1.0, 1.0))
        good = (weight > 0) & (angle <= 3.0 * np.median(angle[weight > 0]) + 1e-9)
    return R
