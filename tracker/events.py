"""Typed messages from the tracker to the mapper (frozen dataclasses; numpy arrays inside are not to be mutated)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class KeyframeEvent:
    """A keyframe secured by the keyframe rule (the fourth most recent frame passed the test)."""

    frame_index: int
    """Position of the keyframe in the input stream."""
    timestamp: float
    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    intrinsics: np.ndarray
    """(4,) fx fy cx cy at the image's size."""
    patch_uv: np.ndarray
    """(M, 2) patch centres in pixels."""
    patch_depth: np.ndarray
    """(M,) z-depth of each patch in tracker units."""
    window_frame_indices: np.ndarray
    """(W,) stream positions of every keyframe still in the window, this one included."""
    window_world_from_cam: np.ndarray
    """(W, 4, 4) their current camera-to-world poses (OpenCV axes); these change as bundle adjustment goes on."""
    window_patch_depth: Optional[np.ndarray] = None
    """(W, M) the current z-depths of those keyframes' patches (tracker units), which bundle adjustment also
    changes; None where the sender has no patches (fixed poses)."""


@dataclass(frozen=True)
class TrackingLost:
    """Tracking failed for a frame; its pose is coasted on the motion model."""

    frame_index: int
    timestamp: float
    reason: str
    reinitialised: bool = False
