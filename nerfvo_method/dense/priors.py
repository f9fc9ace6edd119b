"""The dense prior of one keyframe: depth, normals and their confidence (the backends in `backends/` make it)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from nerfvo_method.dense.normals import normals_from_depth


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


def with_normals(depth: np.ndarray, confidence: np.ndarray, intrinsics: np.ndarray) -> DensePrior:
    """A prior from a depth map alone: normals by differences of the median-blurred depth."""
    smooth = cv2.medianBlur(depth.astype(np.float32), 5)
    smooth = np.where(confidence, smooth, 0.0).astype(np.float32)
    normal, valid = normals_from_depth(smooth, intrinsics, step=3)
    return DensePrior(depth.astype(np.float32), confidence, normal, valid & confidence)
