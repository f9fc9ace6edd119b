"""The tracker's output record: every frame's pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """Every frame's camera-to-world pose (OpenCV axes) in the tracker's world (the first frame's camera)."""

    timestamps: np.ndarray
    """(N,)"""
    world_from_cam: np.ndarray
    """(N, 4, 4)"""
    keyframe: np.ndarray
    """(N,) bool: the frame was kept by the keyframe rule"""
    lost: np.ndarray
    """(N,) bool: tracking was lost at the frame (its pose was coasted)"""
