"""The keyframe record: one keyframe as the tracker secures it, the dense stage reads it and the keyframe store holds
it (the tracker's world, OpenCV camera axes; numpy arrays inside are not to be mutated)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Optional

import numpy as np


NO_IMAGE = np.zeros((0, 0, 3), np.uint8)
"""The image of a keyframe record that does not hold its image (it is in the keyframe's file)."""


@dataclass(frozen=True)
class Keyframe:
    """One keyframe."""

    frame_index: int
    """Position of the keyframe in the input stream."""
    timestamp: float
    """The frame's timestamp (seconds, as the dataset gives it)."""
    image: np.ndarray
    """(H, W, 3) uint8 RGB (`NO_IMAGE` where the record does not hold it)."""
    intrinsics: np.ndarray
    """(4,) fx fy cx cy at the image's size."""
    world_from_cam: np.ndarray
    """(4, 4) camera-to-world (OpenCV axes): the tracker's pose when the record was made."""
    patch_uv: np.ndarray
    """(M, 2) the tracker's patch centres in pixels."""
    patch_depth: np.ndarray
    """(M,) their z-depths in tracker units."""
    prior: Optional[Any] = None
    """The dense stage's `DensePrior` (camera frame), attached downstream; None from the tracker or without a prior."""

    def patch_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, 3) world points of the patches with a finite positive depth, and (P, 2) their pixels."""
        fx, fy, cx, cy = np.asarray(self.intrinsics, np.float64)[:4]
        uv, depth = np.asarray(self.patch_uv, np.float64), np.asarray(self.patch_depth, np.float64)
        ok = np.isfinite(depth) & (depth > 0) & np.all(np.isfinite(uv), axis=1)
        uv, depth = uv[ok], depth[ok]
        cam = np.stack([(uv[:, 0] - cx) / fx * depth, (uv[:, 1] - cy) / fy * depth, depth], 1)
        return cam @ self.world_from_cam[:3, :3].T + self.world_from_cam[:3, 3], uv

    def as_keyframe(self) -> "Keyframe":
        """This record's keyframe fields alone, as a plain `Keyframe` (a message that extends it drops its extras)."""
        return Keyframe(**{f.name: getattr(self, f.name) for f in fields(Keyframe)})
