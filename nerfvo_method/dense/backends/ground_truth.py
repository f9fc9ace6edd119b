"""The dataset's depth as the prior (an oracle, for upper bounds), scaled to the tracker's patch depths."""

from __future__ import annotations

import numpy as np

from nerfvo_method.dense.alignment import align
from nerfvo_method.dense.backend import PriorBackend, PriorInputs
from nerfvo_method.dense.priors import DensePrior, with_normals
from tracker.keyframe import Keyframe


def compute(keyframe: Keyframe, inputs: PriorInputs) -> DensePrior:
    if inputs.gt_depth is None:
        raise ValueError("the ground-truth dense prior needs the dataset's depth")
    depth = align(inputs.alignment, inputs.gt_depth.astype(np.float64), keyframe.patch_uv, keyframe.patch_depth)
    return with_normals(depth, depth > 0, keyframe.intrinsics)


BACKEND = PriorBackend(name="ground-truth", compute=compute, default_alignment="least-squares", needs_patches=False,
                       needs_ground_truth=True, metric=True)
