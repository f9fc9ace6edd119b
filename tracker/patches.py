"""Patch selection: random centres, or biased to image gradient (3M candidates, keep the best M)."""

from __future__ import annotations

import cv2
import numpy as np


def gradient_magnitude(grey: np.ndarray) -> np.ndarray:
    """(H, W) float32 -> (H, W) Sobel gradient magnitude."""
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.magnitude(gx, gy)


def select_patches(grey: np.ndarray, count: int, rng: np.random.Generator, mode: str = "gradient",
                   margin: int = 8) -> np.ndarray:
    """(H, W) float32 image -> (count, 2) float pixel centres (u, v), at least `margin` from the border."""
    h, w = grey.shape
    margin = min(margin, (min(h, w) - 2) // 2)
    candidates = count * 3 if mode == "gradient" else count
    u = rng.integers(margin, w - margin, candidates)
    v = rng.integers(margin, h - margin, candidates)
    if mode == "gradient":
        score = cv2.GaussianBlur(gradient_magnitude(grey), (3, 3), 0)[v, u]
        keep = np.argsort(-score, kind="stable")[:count]
        u, v = u[keep], v[keep]
    return np.stack([u, v], 1).astype(np.float64)


def patch_pixels(centres: np.ndarray, size: int) -> np.ndarray:
    """(M, 2) centres -> (M, size*size, 2) pixel coordinates of each square patch."""
    r = size // 2
    dv, du = np.mgrid[-r : r + 1, -r : r + 1]
    offsets = np.stack([du.ravel(), dv.ravel()], 1)
    return centres[:, None, :] + offsets[None]
