"""Surface normals from a depth map (camera frame, OpenCV axes, pointing towards the camera)."""

from __future__ import annotations

import cv2
import numpy as np
from jaxtyping import Bool, Float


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


def robust_smooth_inverse_depth(depth: Float[np.ndarray, "H W"], confidence: Bool[np.ndarray, "H W"], sigma: float,
                                tau: float = 0.05, iterations: int = 2):
    """Inverse depth smoothed by a Gaussian of `sigma` pixels over the confident pixels (normalised convolution),
    re-weighted `iterations` times by exp(-(r / tau)^2) of each pixel's relative residual r to the smoothed value, so
    that outliers and the other side of a crease count less. A plane's inverse depth is affine in the pixel
    coordinates, so away from its border the smoothing leaves a plane where it is and averages out the stereo noise.

    Returns the smoothed z-depth (H, W) (0 where nothing confident is near or the pixel itself is not confident) and
    the Gaussian-weighted RMS relative residual of the confident pixels around each pixel (H, W): how far the
    neighbourhood is from its smoothed surface (small on planes, large on creases, edges and noisy matches)."""
    c = confidence & (depth > 0)
    inverse = np.where(c, 1.0 / np.maximum(depth, 1e-9), 0.0).astype(np.float32)
    k = 2 * int(np.ceil(3 * sigma)) + 1
    blur = lambda x: cv2.GaussianBlur(x, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)  # noqa: E731
    plain = c.astype(np.float32)
    coverage = blur(plain)  # the unweighted mass: the first pass's, and the RMS residual's normaliser
    weight, mass = plain, coverage
    for iteration in range(iterations + 1):
        if iteration > 0:
            mass = blur(weight)
        smooth = blur(inverse * weight) / np.maximum(mass, 1e-6)
        residual = np.abs(inverse - smooth) / np.maximum(smooth, 1e-9)
        if iteration < iterations:
            weight = (c * np.exp(-((residual / tau) ** 2))).astype(np.float32)
    rms = np.sqrt(blur(plain * residual**2) / np.maximum(coverage, 1e-6))
    smoothed = np.where(c & (mass > 0.05) & (smooth > 0), 1.0 / np.maximum(smooth, 1e-9), 0.0)
    return smoothed.astype(np.float32), rms.astype(np.float32)


def stereo_normals(depth: Float[np.ndarray, "H W"], confidence: Bool[np.ndarray, "H W"], intrinsics: np.ndarray,
                   sigma: float = 8.0, max_residual: float = 0.05, step: int = 6):
    """Normals of a noisy (stereo) depth map: central differences over +-`step` pixels of the robustly smoothed
    depth (`robust_smooth_inverse_depth`), confident where the neighbourhood's RMS relative residual is under
    `max_residual`. Measured on the seed-0 room's stereo depth (7 keyframes): 31.0 degrees mean error over 66 % of
    the pixels with median blur and +-3 px differences; 8.9 degrees over 51 % with these defaults."""
    smoothed, rms = robust_smooth_inverse_depth(depth, confidence, sigma)
    normal, valid = normals_from_depth(smoothed, intrinsics, step=step)
    return normal, valid & confidence & (rms < max_residual)
