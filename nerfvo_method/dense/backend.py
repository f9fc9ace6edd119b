"""The interface of a dense-prior backend: what it declares (its name, default alignment, what it needs) and the
inputs its compute function gets. The registry (`registry.py`) lists the backends."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from nerfvo_method.dense.mvs import MVSConfig
from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import Keyframe


@dataclass(frozen=True)
class Checkpoints:
    """Weight files a backend loads its networks from (never downloaded)."""

    depth: Optional[Path] = None
    normal: Optional[Path] = None


@dataclass(frozen=True)
class PriorInputs:
    """What a backend's compute function may use beside the keyframe itself."""

    neighbours: list[Keyframe] = field(default_factory=list)
    """Keyframes nearest in time (for `needs_neighbours` backends)."""
    alignment: str = "none"
    """How to align the prediction to the keyframe's patch depths (`nerfvo_method.dense.alignment`)."""
    gt_depth: Optional[np.ndarray] = None
    """(H, W) the dataset's depth of the keyframe, metres (for `needs_ground_truth` backends)."""
    model: object = None
    """What the backend's `load` returned (its networks), loaded once with the first prior."""
    mvs: MVSConfig = field(default_factory=MVSConfig)
    """Plane-sweep settings."""


@dataclass(frozen=True)
class PriorBackend:
    """One dense-prior backend."""

    name: str
    """Its name on the command line (`--pipeline.datamanager.dense.backend`)."""
    compute: Callable[[Keyframe, PriorInputs], DensePrior]
    """Dense depth (tracker units), normals (camera frame) and their confidence for a keyframe."""
    default_alignment: str = "none"
    """The alignment to the patch depths unless one is given."""
    gives_prior: bool = True
    """False for the backend that gives no prior at all."""
    needs_patches: bool = True
    """It needs the tracker's patch depths (so the tracker's poses, not fixed ones)."""
    needs_neighbours: bool = False
    """It matches the keyframe against its neighbours, which must have arrived first."""
    needs_ground_truth: bool = False
    """It reads the dataset's depth (an oracle)."""
    metric: bool = False
    """Its depth is in metres: left unaligned where the poses are metric (the ground-truth poses)."""
    check: Optional[Callable[[Checkpoints], None]] = None
    """Raises ValueError, naming the option or file, where the checkpoints it needs are missing."""
    load: Optional[Callable[[Checkpoints], object]] = None
    """Loads its networks from the checkpoints (called once, with the first prior)."""
