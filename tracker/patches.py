"""Patch selection: random centres, or biased to image gradient (3M candidates, keep the best M), passing over
candidates whose neighbourhood is an edge or stripes (where Lucas-Kanade cannot measure the motion along them)."""

from __future__ import annotations

import cv2
import numpy as np


def image_gradients(grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 -> the (H, W) Sobel derivatives along x and y."""
    return cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)


def gradient_magnitude(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """(H, W) Sobel derivatives -> (H, W) gradient magnitude."""
    return cv2.magnitude(gx, gy)


def texture_isotropy(gx: np.ndarray, gy: np.ndarray, window: int) -> np.ndarray:
    """(H, W) Sobel derivatives -> (H, W) in [0, 1]: the smaller over the larger eigenvalue of the structure tensor
    averaged over a window x window neighbourhood: 0 for an edge or stripes (the aperture problem: a patch there
    slides along them), 1 for texture that varies equally in every direction."""
    xx, yy, xy = (cv2.boxFilter(a, cv2.CV_32F, (window, window)) for a in (gx * gx, gy * gy, gx * gy))
    return eigenvalue_ratio(xx, yy, xy)


def eigenvalue_ratio(xx: np.ndarray, yy: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The smaller over the larger eigenvalue of the symmetric 2x2 matrices [[xx, xy], [xy, yy]] (any equal shapes)."""
    trace = xx + yy
    root = np.sqrt(np.maximum((xx - yy) ** 2 + 4 * xy * xy, 0))
    return (trace - root) / np.maximum(trace + root, 1e-6)


def texture_isotropy_at(gx: np.ndarray, gy: np.ndarray, window: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """`texture_isotropy(gx, gy, window)[v, u]` at the (N,) integer points u, v only: the window sums from integral
    images of the (reflect-padded, as OpenCV's box filter) structure tensor's entries instead of three full box
    filters, whose values patch selection reads at a few hundred candidates."""
    r = window // 2
    sums = []
    for a in (gx * gx, gy * gy, gx * gy):
        padded = cv2.copyMakeBorder(a, r, r, r, r, cv2.BORDER_REFLECT_101)
        I = cv2.integral(padded, sdepth=cv2.CV_64F)  # (H + 2r + 1, W + 2r + 1)
        sums.append((I[v + window, u + window] - I[v, u + window] - I[v + window, u] + I[v, u]) / (window * window))
    return eigenvalue_ratio(*sums)


def select_patches(grey: np.ndarray, count: int, rng: np.random.Generator, mode: str = "gradient",
                   margin: int = 8, min_isotropy: float = 0.0, window: int = 15) -> np.ndarray:
    """(H, W) float32 image -> (count, 2) float pixel centres (u, v), at least `margin` from the border.

    'gradient': of 3 x count random candidates, those with the largest (3x3-smoothed) gradient magnitude, taking
    first the candidates whose `texture_isotropy` over `window` is at least `min_isotropy`."""
    h, w = grey.shape
    margin = min(margin, (min(h, w) - 2) // 2)
    candidates = count * 3 if mode == "gradient" else count
    u = rng.integers(margin, w - margin, candidates)
    v = rng.integers(margin, h - margin, candidates)
    if mode == "gradient":
        gx, gy = image_gradients(grey)
        score = cv2.GaussianBlur(gradient_magnitude(gx, gy), (3, 3), 0)[v, u]
        aperture = (texture_isotropy_at(gx, gy, window, u, v) < min_isotropy if min_isotropy > 0
                    else np.zeros(len(u), bool))
        keep = np.lexsort((-score, aperture))[:count]  # textured candidates first, each group by gradient
        u, v = u[keep], v[keep]
    return np.stack([u, v], 1).astype(np.float64)


def patch_pixels(centres: np.ndarray, size: int) -> np.ndarray:
    """(M, 2) centres -> (M, size*size, 2) pixel coordinates of each square patch."""
    r = size // 2
    dv, du = np.mgrid[-r : r + 1, -r : r + 1]
    offsets = np.stack([du.ravel(), dv.ravel()], 1)
    return centres[:, None, :] + offsets[None]
