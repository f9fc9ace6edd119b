"""Surface normals from a depth map (camera frame, OpenCV axes, pointing towards the camera)."""

from __future__ import annotations

import numpy as np
from jaxtyping import Float


def backproject_points(uv: Float[np.ndarray, "... 2"], depth: Float[np.ndarray, "..."],
                       intrinsics: np.ndarray) -> Float[np.ndarray, "... 3"]:
    """Camera-frame points of pixels (u, v) at z-depths (intrinsics fx fy cx cy)."""
    fx, fy, cx, cy = intrinsics
    return np.stack([(uv[..., 0] - cx) / fx * depth, (uv[..., 1] - cy) / fy * depth, depth], -1)


def backproject(depth: Float[np.ndarray, "H W"], intrinsics: np.ndarray) -> Float[np.ndarray, "H W 3"]:
    """Camera-frame points of every pixel (z-depth, intrinsics fx fy cx cy)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return backproject_points(np.stack([u, v], -1), depth, intrinsics)


def normals_from_depth(depth: Float[np.ndarray, "H W"], intrinsics: np.ndarray, max_jump: float = 0.1,
                       step: int = 1):
    """Unit normals (H, W, 3) from central differences (over +-step pixels) of the back-projected points, and a
    validity mask (H, W): pixels at depth discontinuities (relative jump over max_jump) or with missing neighbours
    are invalid. A larger step averages out per-pixel depth noise (stereo)."""
    P = backproject(depth, intrinsics)
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    s = step
    du[:, s:-s] = P[:, 2 * s :] - P[:, : -2 * s]
    dv[s:-s] = P[2 * s :] - P[: -2 * s]
    n = np.cross(dv, du)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(norm, 1e-12)
    # Face the camera: the normal and the viewing ray point in opposite directions.
    n = np.where((np.sum(n * P, -1, keepdims=True) > 0), -n, n)
    d = np.where(depth > 0, depth, np.nan)
    jump_u = np.abs(np.pad(d[:, 2 * s :] - d[:, : -2 * s], ((0, 0), (s, s)), constant_values=np.nan)) / d
    jump_v = np.abs(np.pad(d[2 * s :] - d[: -2 * s], ((s, s), (0, 0)), constant_values=np.nan)) / d
    with np.errstate(invalid="ignore"):
        valid = (depth > 0) & (norm[..., 0] > 0) & (jump_u < max_jump) & (jump_v < max_jump)
    return n.astype(np.float32), valid
