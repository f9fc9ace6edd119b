"""Plane-sweep stereo against the neighbouring keyframes (the default): at the tracker's scale already, at an image
size of at most `MVSConfig.max_side` pixels on the longest side."""

from __future__ import annotations

import cv2
import numpy as np

from dataparsers.stream import Intrinsics
from nerfvo_method.dense.alignment import align, trim_outliers
from nerfvo_method.dense.backend import PriorBackend, PriorInputs
from nerfvo_method.dense.mvs import plane_sweep
from nerfvo_method.dense.normals import stereo_normals
from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import Keyframe


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)


def stereo_factor(width: int, height: int, max_side: int) -> int:
    """The integer factor the stereo divides a (width, height) image by: the least that brings its longest side to
    at most `max_side` pixels (1 for an image within it)."""
    return max(1, -(-max(width, height) // max(1, max_side)))


def _at_stereo_size(grey: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return grey if grey.shape[::-1] == size else cv2.resize(grey, size, interpolation=cv2.INTER_AREA)


def _to_image_size(prior: DensePrior, size: tuple[int, int]) -> DensePrior:
    """The prior of the stereo's image at the keyframe's (width, height): each pixel takes the value of the stereo
    pixel it lies in (no depth is made up between a foreground and a background)."""
    if prior.depth.shape[::-1] == size:
        return prior
    near = lambda x: cv2.resize(x, size, interpolation=cv2.INTER_NEAREST)  # noqa: E731
    return DensePrior(near(prior.depth), near(prior.depth_confidence.astype(np.uint8)).astype(bool),
                      near(np.ascontiguousarray(prior.normal, np.float32)),
                      near(prior.normal_confidence.astype(np.uint8)).astype(bool))


def compute(keyframe: Keyframe, inputs: PriorInputs) -> DensePrior:
    if not inputs.neighbours:
        raise ValueError("multi-view stereo needs at least one neighbouring keyframe")
    mvs = inputs.mvs
    h, w = keyframe.image.shape[:2]
    factor = stereo_factor(w, h, mvs.max_side)
    size = (w // factor, h // factor)
    camera, patch_uv = Intrinsics(w, h, *np.asarray(keyframe.intrinsics, np.float64)[:4]), keyframe.patch_uv
    if factor > 1:  # the intrinsics and the patch pixels at that size (pixel centres at integers, as `resized`'s)
        camera = camera.resized(*size)
        patch_uv = (np.asarray(patch_uv, np.float64) + 0.5) * [size[0] / w, size[1] / h] - 0.5
    intrinsics, K = camera.as_array(), camera.K()
    d = keyframe.patch_depth[trim_outliers(keyframe.patch_depth)]
    depth_range = (float(d.min()) / mvs.range_margin, float(d.max()) * mvs.range_margin)
    cam_from_world = np.linalg.inv(keyframe.world_from_cam)
    depth, confident = plane_sweep(
        _at_stereo_size(_grey(keyframe.image), size), [_at_stereo_size(_grey(n.image), size) for n in inputs.neighbours],
        K, [cam_from_world @ n.world_from_cam for n in inputs.neighbours], depth_range, mvs,
    )
    if inputs.alignment != "none":
        depth = align(inputs.alignment, depth.astype(np.float64), patch_uv, keyframe.patch_depth)
    confident = confident & (depth > 0)
    normal, normal_ok = stereo_normals(depth, confident, intrinsics, mvs.normal_sigma, mvs.normal_max_residual)
    return _to_image_size(DensePrior(depth.astype(np.float32), confident, normal, normal_ok), (w, h))


BACKEND = PriorBackend(name="mvs", compute=compute, needs_neighbours=True)
