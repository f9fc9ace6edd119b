"""The dense geometry stage: one `DensePrior` per keyframe from a chosen backend, aligned to the patch depths."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

import cv2
import numpy as np

from nerfvo_method.dense.alignment import align, trim_outliers
from nerfvo_method.dense.mvs import MVSConfig, plane_sweep
from nerfvo_method.dense.normals import normals_from_depth, stereo_normals
from tracker.patches import patch_pixels

Backend = Literal["mvs", "omnidata", "sparse", "ground-truth", "none"]
DEFAULT_ALIGNMENT = {"mvs": "none", "omnidata": "gaussian", "sparse": "none", "ground-truth": "least-squares",
                     "none": "none"}
"""mvs and sparse are at the tracker's scale already; a metric ground truth is scaled to it; Omnidata's relative
depth is aligned by the paper's equation 4."""


@dataclass(frozen=True)
class KeyframeView:
    """What the dense stage sees of one keyframe."""

    image: np.ndarray
    """(H, W, 3) uint8 RGB"""
    intrinsics: np.ndarray
    """(4,) fx fy cx cy"""
    world_from_cam: np.ndarray
    """(4, 4) tracker pose, OpenCV axes"""
    patch_uv: np.ndarray
    """(M, 2)"""
    patch_depth: np.ndarray
    """(M,) tracker units"""


@dataclass(frozen=True)
class DensePrior:
    depth: np.ndarray
    """(H, W) float32 z-depth in tracker units; 0 where unknown"""
    depth_confidence: np.ndarray
    """(H, W) bool"""
    normal: np.ndarray
    """(H, W, 3) float32 unit normals in the camera frame (OpenCV axes)"""
    normal_confidence: np.ndarray
    """(H, W) bool"""


def _sparse_prior(view: KeyframeView) -> DensePrior:
    h, w = view.image.shape[:2]
    depth = np.zeros((h, w), np.float32)
    keep = trim_outliers(view.patch_depth)
    pixels = np.round(patch_pixels(view.patch_uv[keep], 3)).astype(int)  # the 3x3 patch shares its depth
    u = np.clip(pixels[..., 0], 0, w - 1)
    v = np.clip(pixels[..., 1], 0, h - 1)
    depth[v, u] = np.repeat(view.patch_depth[keep][:, None], pixels.shape[1], 1)
    return DensePrior(depth, depth > 0, np.zeros((h, w, 3), np.float32), np.zeros((h, w), bool))


def _with_normals(depth: np.ndarray, confidence: np.ndarray, intrinsics: np.ndarray) -> DensePrior:
    smooth = cv2.medianBlur(depth.astype(np.float32), 5)
    smooth = np.where(confidence, smooth, 0.0).astype(np.float32)
    normal, valid = normals_from_depth(smooth, intrinsics, step=3)
    return DensePrior(depth.astype(np.float32), confidence, normal, valid & confidence)


def dense_prior(backend: Backend, view: KeyframeView, neighbours: list[KeyframeView],
                gt_depth: Optional[np.ndarray] = None, alignment: Optional[str] = None,
                mvs: MVSConfig = MVSConfig(), omnidata=None) -> DensePrior:
    """Dense depth, normals and confidence for `view`, aligned to its patch depths."""
    h, w = view.image.shape[:2]
    method = alignment or DEFAULT_ALIGNMENT[backend]
    if backend == "none":
        empty = np.zeros((h, w), bool)
        return DensePrior(np.zeros((h, w), np.float32), empty, np.zeros((h, w, 3), np.float32), empty)
    if backend == "sparse":
        return _sparse_prior(view)
    if backend == "ground-truth":
        if gt_depth is None:
            raise ValueError("the ground-truth dense prior needs the dataset's depth")
        depth = align(method, gt_depth.astype(np.float64), view.patch_uv, view.patch_depth)
        return _with_normals(depth, depth > 0, view.intrinsics)
    if backend == "mvs":
        if not neighbours:
            raise ValueError("multi-view stereo needs at least one neighbouring keyframe")
        fx, fy, cx, cy = view.intrinsics
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        grey = lambda im: cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32)  # noqa: E731
        keep = trim_outliers(view.patch_depth)
        d = view.patch_depth[keep]
        depth_range = (float(d.min()) / mvs.range_margin, float(d.max()) * mvs.range_margin)
        cam_from_world = np.linalg.inv(view.world_from_cam)
        depth, confident = plane_sweep(
            grey(view.image), [grey(n.image) for n in neighbours], K,
            [cam_from_world @ n.world_from_cam for n in neighbours], depth_range, mvs,
        )
        if method != "none":
            depth = align(method, depth.astype(np.float64), view.patch_uv, view.patch_depth)
        confident = confident & (depth > 0)
        normal, normal_ok = stereo_normals(depth, confident, view.intrinsics, mvs.normal_sigma, mvs.normal_max_residual)
        return DensePrior(depth.astype(np.float32), confident, normal, normal_ok)
    if backend == "omnidata":
        if omnidata is None:
            raise ValueError("the omnidata prior needs an OmnidataPredictor (its checkpoint files)")
        relative, normal = omnidata(view.image)
        depth = align(method, relative.astype(np.float64), view.patch_uv, view.patch_depth)
        confident = depth > 0
        if normal is None:  # no normal network: normals from the aligned depth
            return _with_normals(depth, confident, view.intrinsics)
        return DensePrior(depth, confident, normal, np.isfinite(normal).all(-1))
    raise ValueError(f"unknown dense prior backend {backend!r}")
