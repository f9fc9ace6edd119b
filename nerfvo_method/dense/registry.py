"""The registry of dense-prior backends. Adding one: a module in `backends/` with its `BACKEND`, and one entry in
`_BACKENDS` below; the command line's choices come from here."""

from __future__ import annotations

from typing import Literal, Optional

import numpy as np

from nerfvo_method.dense.backend import PriorBackend, PriorInputs
from nerfvo_method.dense.backends import ground_truth, mvs, none, omnidata, sparse
from nerfvo_method.dense.mvs import MVSConfig
from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import Keyframe

_BACKENDS = (mvs.BACKEND, omnidata.BACKEND, sparse.BACKEND, ground_truth.BACKEND, none.BACKEND)
BACKENDS: dict[str, PriorBackend] = {backend.name: backend for backend in _BACKENDS}

BackendName = Literal[tuple(BACKENDS)]  # type: ignore[valid-type]
"""A registered backend's name."""
BackendChoice = Literal[("auto", *BACKENDS)]  # type: ignore[valid-type]
"""A backend's name, or 'auto' (stereo with the tracker's poses, none with fixed poses)."""


def backend(name: str) -> PriorBackend:
    """The registered backend of this name (ValueError naming the choices otherwise)."""
    if name not in BACKENDS:
        raise ValueError(f"unknown dense prior backend {name!r} (known: {', '.join(BACKENDS)})")
    return BACKENDS[name]


def dense_prior(name: str, view: Keyframe, neighbours: list[Keyframe], gt_depth: Optional[np.ndarray] = None,
                alignment: Optional[str] = None, mvs: MVSConfig = MVSConfig(), omnidata=None) -> DensePrior:
    """Dense depth, normals and confidence for `view` from the named backend, aligned to its patch depths."""
    chosen = backend(name)
    inputs = PriorInputs(neighbours=neighbours, alignment=alignment or chosen.default_alignment, gt_depth=gt_depth,
                         model=omnidata, mvs=mvs)
    return chosen.compute(view, inputs)
