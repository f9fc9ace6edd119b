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
    segment: np.ndarray
    """(N,) int: the initialisation each frame's pose comes from, 0 until the first re-initialisation after a loss,
    then 1, ...; segments are not joined: each has its own origin (where the last one was lost) and scale"""

    def reinitialised(self) -> np.ndarray:
        """The frame positions where a re-initialised segment starts (empty where tracking was never re-initialised)."""
        return segment_starts(self.segment)


def segment_starts(segment: np.ndarray) -> np.ndarray:
    """The positions where the (N,) segment index rises: where each re-initialised segment starts."""
    return np.flatnonzero(np.diff(segment) > 0) + 1
