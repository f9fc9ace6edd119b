"""Brightness change between two frames: one gain and one offset per pair of frames (as auto-exposure gives), so
that Lucas-Kanade compares the two frames at the same exposure.

DSO models the same change (an affine brightness transfer per frame pair). Here it is fitted before any match is
known: from the mean grey level and its spread in a wide window around each patch in the source frame and around
its current reprojection in the target, which a few pixels of pose error barely change."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

MIN_WINDOWS = 12
"""Fewer windows seen in both frames than this: no fit (the identity)."""
MIN_SPREAD = 1.0
"""Windows whose grey levels vary less than this (standard deviation, grey levels) say nothing about the gain."""


def apply_brightness(grey: np.ndarray, gain: float, offset: float) -> np.ndarray:
    """(H, W) uint8 -> (H, W) uint8: gain * grey + offset, rounded and saturated to [0, 255]."""
    return cv2.addWeighted(grey, float(gain), grey, 0.0, float(offset))


def brightness_change(gain: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(P,) the mean absolute change that gain * grey + offset makes to the grey levels in [0, 255]."""
    low, high = offset, (gain - 1.0) * 255.0 + offset  # the change at grey 0 and at grey 255
    same_sign = low * high >= 0
    crossing = (low**2 + high**2) / (2.0 * np.maximum(np.abs(low) + np.abs(high), 1e-12))
    return np.where(same_sign, np.abs(low + high) / 2.0, crossing)


def window_statistics(grey: np.ndarray, window: int) -> np.ndarray:
    """(H, W) uint8 -> (2, H, W) float32: the mean grey level and its standard deviation over the window x window
    square around each pixel."""
    g = grey.astype(np.float32)
    mean = cv2.boxFilter(g, cv2.CV_32F, (window, window), borderType=cv2.BORDER_REFLECT)
    square = cv2.boxFilter(g * g, cv2.CV_32F, (window, window), borderType=cv2.BORDER_REFLECT)
    return np.stack([mean, np.sqrt(np.maximum(square - mean * mean, 0.0))])


def nearest_pixels(uv: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """uv (..., 2) pixel positions -> (flat index (...,) into a w x h image, inside (...,)): the nearest pixel's,
    0 where it lies outside the image (inside False, as for NaN)."""
    col, row = np.rint(uv[..., 0]), np.rint(uv[..., 1])
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)  # (False for NaN)
    return np.where(inside, row * w + col, 0.0).astype(np.intp), inside


def sample_nearest(images: Sequence[np.ndarray], uv: np.ndarray) -> np.ndarray:
    """P images (C, H, W), uv (P, M, 2) pixel positions in each -> (C, P, M) the nearest pixel's values, NaN
    outside the image."""
    c, h, w = images[0].shape
    index, inside = nearest_pixels(uv, w, h)
    values = np.stack([image.reshape(c, h * w)[:, i] for image, i in zip(images, index)], 1)
    return np.where(inside, values, np.nan)


def _row_median(x: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """x (P, N), keep (P, N) -> (P,) the median of each row's kept entries (0 for a row with none); a sort, as
    np.nanmedian's masked arrays are a hundred times slower at this size."""
    count = keep.sum(1)
    ordered = np.sort(np.where(keep, x, np.inf), axis=1)
    low = np.maximum((count - 1) // 2, 0)
    high = np.maximum(count // 2, 0)
    rows = np.arange(len(x))
    return np.where(count > 0, 0.5 * (ordered[rows, low] + ordered[rows, high]), 0.0)


def fit_brightness(source: np.ndarray, target: np.ndarray, max_gain_change: float = 1.0, iterations: int = 2
                   ) -> tuple[np.ndarray, np.ndarray]:
    """source, target (2, P, N) window means and standard deviations at corresponding places in P pairs of frames
    (NaN: not seen) -> (gain, offset) (P,) such that target grey ~ gain * source grey + offset.

    The gain is the median ratio of the windows' standard deviations (textured windows: at least `MIN_SPREAD`), the
    offset the median of the means' residual; windows whose residual lies far from the others' (occlusion, a wrong
    reprojection; 3 scaled median absolute deviations, at least 2 grey levels) are then left out and both fitted
    again. With fewer than `MIN_WINDOWS` textured windows seen in both frames: nothing (gain 1, offset 0). The gain
    is kept within [1 / (1 + max_gain_change), 1 + max_gain_change]."""
    (s_mean, s_std), (t_mean, t_std) = source, target
    keep = np.isfinite(s_mean) & np.isfinite(t_mean) & (s_std >= MIN_SPREAD) & (t_std > 0)
    ratio = np.where(keep, t_std / np.where(keep, s_std, 1.0), 1.0)
    s_mean, t_mean = np.where(keep, s_mean, 0.0), np.where(keep, t_mean, 0.0)
    P = s_mean.shape[0]
    gain, offset = np.ones(P), np.zeros(P)
    fitted = keep.sum(1) >= MIN_WINDOWS
    for _ in range(iterations):
        gain = np.clip(_row_median(ratio, keep), 1.0 / (1.0 + max_gain_change), 1.0 + max_gain_change)
        residual = t_mean - gain[:, None] * s_mean
        offset = _row_median(residual, keep)
        spread = np.maximum(3.0 * 1.4826 * _row_median(np.abs(residual - offset[:, None]), keep), 2.0)
        keep &= np.abs(residual - offset[:, None]) <= spread[:, None]
        fitted &= keep.sum(1) >= MIN_WINDOWS
    return np.where(fitted, gain, 1.0), np.where(fitted, offset, 0.0)
