"""The paper's prior: Omnidata's DPT-Hybrid depth (and normal) networks from checkpoint files the user gives, the
relative depth aligned by the paper's equation 4."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nerfvo_method.dense.alignment import align
from nerfvo_method.dense.backend import Checkpoints, PriorBackend, PriorInputs
from nerfvo_method.dense.priors import DensePrior, with_normals
from tracker.keyframe import Keyframe


def check(checkpoints: Checkpoints) -> None:
    if checkpoints.depth is None:
        raise ValueError("the 'omnidata' prior needs --pipeline.datamanager.dense.omnidata-depth-checkpoint "
                         "(Omnidata's DPT-Hybrid depth weights; nothing is downloaded)")
    for path in (checkpoints.depth, checkpoints.normal):
        if path is not None and not Path(path).is_file():
            raise ValueError(f"{path}: Omnidata checkpoint not found")


def load(checkpoints: Checkpoints):
    from nerfvo_method.dense.omnidata import OmnidataPredictor

    check(checkpoints)
    try:
        return OmnidataPredictor(checkpoints.depth, checkpoints.normal)
    except FileNotFoundError as err:
        raise ValueError(str(err)) from None


def compute(keyframe: Keyframe, inputs: PriorInputs) -> DensePrior:
    if inputs.model is None:
        raise ValueError("the omnidata prior needs an OmnidataPredictor (its checkpoint files)")
    relative, normal = inputs.model(keyframe.image)
    depth = align(inputs.alignment, relative.astype(np.float64), keyframe.patch_uv, keyframe.patch_depth)
    confident = depth > 0
    if normal is None:  # no normal network: normals from the aligned depth
        return with_normals(depth, confident, keyframe.intrinsics)
    return DensePrior(depth, confident, normal, np.isfinite(normal).all(-1))


BACKEND = PriorBackend(name="omnidata", compute=compute, default_alignment="gaussian", check=check, load=load)
