"""No dense prior (the default with fixed poses)."""

from __future__ import annotations

import numpy as np

from nerfvo_method.dense.backend import PriorBackend, PriorInputs
from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import Keyframe


def compute(keyframe: Keyframe, inputs: PriorInputs) -> DensePrior:
    h, w = keyframe.image.shape[:2]
    empty = np.zeros((h, w), bool)
    return DensePrior(np.zeros((h, w), np.float32), empty, np.zeros((h, w, 3), np.float32), empty)


BACKEND = PriorBackend(name="none", compute=compute, gives_prior=False, needs_patches=False)
