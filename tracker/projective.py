"""Reprojection of inverse-depth patches between frames, and its analytic Jacobians.

Poses are cam_from_world (world-to-camera) 4x4 matrices, OpenCV axes; patch points are pixel coordinates (u, v)
in their source frame with one inverse depth d; intrinsics are (fx, fy, cx, cy).
"""

from __future__ import annotations

import numpy as np
import torch

from tracker.lie import adjoint, inverse

MIN_DEPTH = 0.05
"""Points closer than this (in tracker units, after transfer) are invalid."""


def transfer(
    cam_from_world_i: torch.Tensor, cam_from_world_j: torch.Tensor, uv: torch.Tensor, inv_depth: torch.Tensor,
    intrinsics: torch.Tensor,
):
    """Reprojects points of frame i into frame j.

    cam_from_world_i, cam_from_world_j: (E, 4, 4); uv: (E, 2) pixels in i; inv_depth: (E,); intrinsics: (4,).
    Returns uv_j (E, 2), the homogeneous point in j (E, 4) as (X, Y, Z, d), and j_from_i (E, 4, 4).
    """
    j_from_i = cam_from_world_j @ inverse(cam_from_world_i)
    uv_j, point_j = reproject(j_from_i, uv, inv_depth, intrinsics)
    return uv_j, point_j, j_from_i


def reproject(j_from_i: torch.Tensor, uv: torch.Tensor, inv_depth: torch.Tensor, intrinsics: torch.Tensor):
    """`transfer` given each point's j_from_i (E, 4, 4) (formed once per pair of frames by the caller): uv (E, 2)
    pixels in i, inv_depth (E,) -> uv_j (E, 2) and the homogeneous point in j (E, 4) as (X, Y, Z, d)."""
    fx, fy, cx, cy = intrinsics
    ray = torch.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, torch.ones_like(uv[:, 0])], -1)
    P = (j_from_i[:, :3, :3] @ ray[..., None])[..., 0] + j_from_i[:, :3, 3] * inv_depth[:, None]
    Z = P[:, 2]
    Zs = torch.where(Z.abs() < 1e-6, torch.full_like(Z, 1e-6), Z)
    uv_j = torch.stack([fx * P[:, 0] / Zs + cx, fy * P[:, 1] / Zs + cy], -1)
    return uv_j, torch.cat([P, inv_depth[:, None]], -1)


def reproject_pairs(j_from_i: np.ndarray, uv: np.ndarray, inv_depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """`reproject` in numpy for P pairs of frames, each pair's transform shared by its M points: j_from_i (P, 4, 4),
    uv (P, M, 2) pixels in i, inv_depth (P, M) -> uv_j (P, M, 2) (the measurement's and the keyframe rule's
    reprojections; no per-point 4x4 matrices)."""
    return transfer_pairs(j_from_i, uv, inv_depth, intrinsics)[0]


def _points_in_target(j_from_i: np.ndarray, uv: np.ndarray, inv_depth: np.ndarray, intrinsics: np.ndarray
                      ) -> np.ndarray:
    """(P, M, 3) each patch point in camera j, scaled by its inverse depth in i: R ray + t d."""
    fx, fy, cx, cy = intrinsics
    ray = np.stack([(uv[..., 0] - cx) / fx, (uv[..., 1] - cy) / fy, np.ones(uv.shape[:-1])], -1)  # (P, M, 3)
    return ray @ np.swapaxes(j_from_i[:, :3, :3], -1, -2) + j_from_i[:, None, :3, 3] * inv_depth[..., None]


def _project_pairs(P: np.ndarray, inv_depth: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    fx, fy, cx, cy = intrinsics
    Z = P[..., 2]
    Zs = np.where(np.abs(Z) < 1e-6, 1e-6, Z)
    uv_j = np.stack([fx * P[..., 0] / Zs + cx, fy * P[..., 1] / Zs + cy], -1)
    return uv_j, Z > MIN_DEPTH * inv_depth


def transfer_pairs(j_from_i: np.ndarray, uv: np.ndarray, inv_depth: np.ndarray, intrinsics: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """`reproject_pairs` and whether each point lies in front of camera j: (uv_j (P, M, 2), in_front (P, M)), in
    front where its depth in j exceeds MIN_DEPTH (as bundle adjustment counts an edge)."""
    return _project_pairs(_points_in_target(j_from_i, uv, inv_depth, intrinsics), inv_depth, intrinsics)


def transfer_pairs_with_jacobian(j_from_i: np.ndarray, uv: np.ndarray, inv_depth: np.ndarray, intrinsics: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`transfer_pairs` and its d(uv_j) / d(uv_i) (P, M, 2, 2) at a fixed inverse depth (the patch taken as a plane
    facing camera i): how a patch's neighbourhood in frame i appears in frame j, its change of scale and its turn.
    Rows: u_j, v_j; columns: u_i, v_i."""
    fx, fy = intrinsics[0], intrinsics[1]
    P = _points_in_target(j_from_i, uv, inv_depth, intrinsics)
    uv_j, in_front = _project_pairs(P, inv_depth, intrinsics)
    iz = 1.0 / np.where(np.abs(P[..., 2]) < 1e-6, 1e-6, P[..., 2])
    # d(uv_j)/dP (P, M, 2, 3) times dP/d(uv_i) = R's first two columns over fx, fy
    du = np.stack([fx * iz, np.zeros_like(iz), -fx * P[..., 0] * iz * iz], -1)
    dv = np.stack([np.zeros_like(iz), fy * iz, -fy * P[..., 1] * iz * iz], -1)
    d_ray = j_from_i[:, None, :3, :2] * np.array([1.0 / fx, 1.0 / fy])  # (P, 1, 3, 2)
    return uv_j, in_front, np.stack([du, dv], -2) @ d_ray


def target_jacobians(point_j: torch.Tensor, t_ji: torch.Tensor, intrinsics: torch.Tensor):
    """Jacobians of uv_j, in closed form, for a left perturbation T_j <- Exp(xi) T_j of cam_from_world_j (xi = (v, w))
    and for the inverse depth.

    point_j: (E, 4) homogeneous (X, Y, Z, d) in j; t_ji: (E, 3) the translation of j_from_i. Returns Jj (E, 2, 6),
    Jd (E, 2). (d(uv)/d(P) [d I, -[P]x] with x = X / Z, y = Y / Z; Jd = d(uv)/d(P) t_ji.)"""
    fx, fy = intrinsics[0], intrinsics[1]
    X, Y, Z, d = point_j.unbind(-1)
    iz = 1.0 / torch.where(Z.abs() < 1e-6, torch.full_like(Z, 1e-6), Z)
    x, y = X * iz, Y * iz
    zero = torch.zeros_like(x)
    Jj = torch.stack([
        torch.stack([fx * d * iz, zero, -fx * x * d * iz, -fx * x * y, fx * (1 + x * x), -fx * y], -1),
        torch.stack([zero, fy * d * iz, -fy * y * d * iz, -fy * (1 + y * y), fy * x * y, fy * x], -1),
    ], -2)
    Jd = torch.stack([fx * iz * (t_ji[:, 0] - x * t_ji[:, 2]), fy * iz * (t_ji[:, 1] - y * t_ji[:, 2])], -1)
    return Jj, Jd


def transfer_jacobians(point_j: torch.Tensor, j_from_i: torch.Tensor, intrinsics: torch.Tensor):
    """Jacobians of uv_j for left perturbations T <- Exp(xi) T of cam_from_world_i and _j and for the inverse depth.

    point_j: (E, 4) homogeneous (X, Y, Z, d) in j; j_from_i: (E, 4, 4). Returns Ji (E, 2, 6), Jj (E, 2, 6),
    Jd (E, 2)."""
    Jj, Jd = target_jacobians(point_j, j_from_i[:, :3, 3], intrinsics)
    # T_j T_i^-1 with T_i <- Exp(xi) T_i becomes T_ji Exp(-xi) = Exp(-Ad(T_ji) xi) T_ji.
    Ji = -Jj @ adjoint(j_from_i)
    return Ji, Jj, Jd


def apply_homography(H, uv):
    """(3, 3) homography applied to (..., 2) pixel coordinates (numpy); NaN stays NaN."""
    import numpy as np

    p = uv @ H[:2, :2].T + H[:2, 2]
    w = uv @ H[2, :2] + H[2, 2]
    return p / np.where(np.abs(w) < 1e-12, 1e-12, w)[..., None]
