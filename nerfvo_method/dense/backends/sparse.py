"""The tracker's patch depths alone: each 3x3 patch shares its depth, no normals."""

from __future__ import annotations

import numpy as np

from nerfvo_method.dense.alignment import trim_outliers
from nerfvo_method.dense.backend import PriorBackend, PriorInputs
from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import Keyframe
from tracker.patches import patch_pixels


def compute(keyframe: Keyframe, inputs: PriorInputs) -> DensePrior:
    h, w = keyframe.image.shape[:2]
    depth = np.zeros((h, w), np.float32)
    keep = trim_outliers(keyframe.patch_depth)
    pixels = np.round(patch_pixels(keyframe.patch_uv[keep], 3)).astype(int)  # (M, 9, 2)
    u = np.clip(pixels[..., 0], 0, w - 1)
    v = np.clip(pixels[..., 1], 0, h - 1)
    depth[v, u] = np.repeat(keyframe.patch_depth[keep][:, None], pixels.shape[1], 1)
    return DensePrior(depth, depth > 0, np.zeros((h, w, 3), np.float32), np.zeros((h, w), bool))


BACKEND = PriorBackend(name="sparse", compute=compute)
