"""Plane-sweep stereo against the neighbouring keyframes (the default): at the tracker's scale already."""

from __future__ import annotations

import cv2
import numpy as np

from nerfvo_method.dense.alignment import align, trim_outliers
from nerfvo_method.dense.backend import PriorBackend, PriorInputs
from nerfvo_method.dense.mvs import plane_sweep
from nerfvo_method.dense.normals import stereo_normals
from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import Keyframe


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)


def compute(keyframe: Keyframe, inputs: PriorInputs) -> DensePrior:
    if not inputs.neighbours:
        raise ValueError("multi-view stereo needs at least one neighbouring keyframe")
    mvs = inputs.mvs
    fx, fy, cx, cy = keyframe.intrinsics
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    d = keyframe.patch_depth[trim_outliers(keyframe.patch_depth)]
    depth_range = (float(d.min()) / mvs.range_margin, float(d.max()) * mvs.range_margin)
    cam_from_world = np.linalg.inv(keyframe.world_from_cam)
    depth, confident = plane_sweep(
        _grey(keyframe.image), [_grey(n.image) for n in inputs.neighbours], K,
        [cam_from_world @ n.world_from_cam for n in inputs.neighbours], depth_range, mvs,
    )
    if inputs.alignment != "none":
        depth = align(inputs.alignment, depth.astype(np.float64), keyframe.patch_uv, keyframe.patch_depth)
    confident = confident & (depth > 0)
    normal, normal_ok = stereo_normals(depth, confident, keyframe.intrinsics, mvs.normal_sigma,
                                       mvs.normal_max_residual)
    return DensePrior(depth.astype(np.float32), confident, normal, normal_ok)


BACKEND = PriorBackend(name="mvs", compute=compute, needs_neighbours=True)
