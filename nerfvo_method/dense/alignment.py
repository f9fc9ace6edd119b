"""Alignment of a dense depth prediction to the tracker's sparse patch depths (the paper's ablation table).

Pure functions: `dense` is the (H, W) prediction, `sparse_uv` (N, 2) pixel coordinates of the patches and
`sparse_depth` (N,) their depths from the tracker; each returns the aligned (H, W) depth."""

from __future__ import annotations

from typing import Callable, Literal

import numpy as np
from jaxtyping import Float

Alignment = Literal["none", "min-max", "least-squares", "gaussian", "gaussian-relaxed"]


def sample_at(dense: Float[np.ndarray, "H W"], uv: Float[np.ndarray, "N 2"]) -> Float[np.ndarray, "N"]:
    """Nearest-pixel values of `dense` at uv (clipped into the image)."""
    h, w = dense.shape
    u = np.clip(np.round(uv[:, 0]).astype(np.int64), 0, w - 1)
    v = np.clip(np.round(uv[:, 1]).astype(np.int64), 0, h - 1)
    return dense[v, u]


def trim_outliers(values: Float[np.ndarray, "N"], low: float = 1 / 12, high: float = 11 / 12) -> np.ndarray:
    """(N,) bool: the values inside the [low, high] quantiles (the official code's trimming of patch depths)."""
    if len(values) < 4:
        return np.ones(len(values), bool)
    lo, hi = np.quantile(values, [low, high])
    return (values >= lo) & (values <= hi)


def _pairs(dense, sparse_uv, sparse_depth, trim: bool):
    d_hat = sample_at(dense, sparse_uv)
    ok = np.isfinite(sparse_depth) & (sparse_depth > 0) & np.isfinite(d_hat) & (d_hat > 0)
    if trim:
        keep = np.zeros_like(ok)
        keep[ok] = trim_outliers(sparse_depth[ok])
        ok = keep
    if ok.sum() < 2:
        raise ValueError(f"alignment needs at least 2 valid patch depths, got {int(ok.sum())}")
    return d_hat[ok], sparse_depth[ok]


def align_none(dense, sparse_uv, sparse_depth, trim: bool = True):
    """The prediction as it is."""
    return dense.copy()


def align_min_max(dense, sparse_uv, sparse_depth, trim: bool = True):
    """Maps the dense map's [min, max] onto the sparse depths' [min, max]."""
    _, s = _pairs(dense, sparse_uv, sparse_depth, trim)
    valid = dense[dense > 0]
    d_min, d_max = float(valid.min()), float(valid.max())
    alpha = (s.max() - s.min()) / max(d_max - d_min, 1e-9)
    return alpha * (dense - d_min) + s.min()


def align_least_squares(dense, sparse_uv, sparse_depth, trim: bool = True):
    """Scale and shift minimising sum (alpha d_hat + beta - s)^2 over the patches (Wofk et al. 2023)."""
    d, s = _pairs(dense, sparse_uv, sparse_depth, trim)
    A = np.stack([d, np.ones_like(d)], 1)
    (alpha, beta), *_ = np.linalg.lstsq(A, s, rcond=None)
    return alpha * dense + beta


def align_gaussian(dense, sparse_uv, sparse_depth, trim: bool = True):
    """The paper's equation 4: alpha = sigma_s / sigma_hat_d, beta = mu_d (mu_s / mu_hat_d - alpha), with mu_d the
    dense map's mean and the hatted moments those of the dense map at the patches."""
    d, s = _pairs(dense, sparse_uv, sparse_depth, trim)
    valid = dense[dense > 0]
    mu_d = float(valid.mean())
    alpha = s.std() / max(d.std(), 1e-9)
    beta = mu_d * (s.mean() / max(d.mean(), 1e-9) - alpha)
    return alpha * dense + beta


def align_gaussian_relaxed(dense, sparse_uv, sparse_depth, trim: bool = True):
    """The relaxed form (mu_d taken as mu_hat_d): alpha = sigma_s / sigma_hat_d, beta = mu_s - alpha mu_hat_d."""
    d, s = _pairs(dense, sparse_uv, sparse_depth, trim)
    alpha = s.std() / max(d.std(), 1e-9)
    return alpha * dense + (s.mean() - alpha * d.mean())


ALIGNMENTS: dict[str, Callable[..., np.ndarray]] = {
    "none": align_none,
    "min-max": align_min_max,
    "least-squares": align_least_squares,
    "gaussian": align_gaussian,
    "gaussian-relaxed": align_gaussian_relaxed,
}


def align(method: str, dense, sparse_uv, sparse_depth, trim: bool = True) -> np.ndarray:
    """Aligns and clips at zero (an alignment can push the far tail below zero); invalid input pixels stay 0."""
    out = ALIGNMENTS[method](dense, sparse_uv, sparse_depth, trim)
    return np.where(dense > 0, np.clip(out, 0, None), 0.0).astype(np.float32)
