"""Typed messages from the tracker to the mapper (frozen dataclasses; numpy arrays inside are not to be mutated)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from tracker.keyframe import Keyframe


@dataclass(frozen=True)
class KeyframeEvent(Keyframe):
    """A keyframe secured by the keyframe rule (the fourth most recent frame passed the test), with the window's
    current state, which bundle adjustment goes on changing."""

    window_frame_indices: np.ndarray = field(kw_only=True)
    """(W,) stream positions of every keyframe still in the window, this one included."""
    window_world_from_cam: np.ndarray = field(kw_only=True)
    """(W, 4, 4) their current camera-to-world poses (OpenCV axes)."""
    window_patch_depth: Optional[np.ndarray] = field(default=None, kw_only=True)
    """(W, M) the current z-depths of those keyframes' patches (tracker units); None where the sender has no patches
    (fixed poses)."""


@dataclass(frozen=True)
class TrackingLost:
    """Tracking failed for a frame; its pose is coasted on the motion model."""

    frame_index: int
    timestamp: float
    reason: str
    reinitialised: bool = False
