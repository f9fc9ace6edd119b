"""Coordinate conventions: the one place where OpenCV camera axes become nerfstudio's.

The tracker and the datasets use OpenCV camera axes (x right, y down, z forward). nerfstudio's cameras use OpenGL
axes (x right, y up, z back). The world frame is not changed by this conversion, only the camera's axes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

_FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])


def opencv_to_nerfstudio(world_from_cam: np.ndarray) -> np.ndarray:
    """(..., 4, 4) camera-to-world with OpenCV camera axes -> the same camera with nerfstudio (OpenGL) axes."""
    return world_from_cam @ _FLIP_YZ


def nerfstudio_to_opencv(world_from_cam: np.ndarray) -> np.ndarray:
    """Inverse of `opencv_to_nerfstudio` (the flip is its own inverse)."""
    return world_from_cam @ _FLIP_YZ


def opencv_to_nerfstudio_torch(world_from_cam: torch.Tensor) -> torch.Tensor:
    """Torch version of `opencv_to_nerfstudio` for (..., 3 or 4, 4) tensors."""
    import torch

    flip = torch.tensor([1.0, -1.0, -1.0], dtype=world_from_cam.dtype, device=world_from_cam.device)
    out = world_from_cam.clone()
    out[..., :3, :3] = out[..., :3, :3] * flip
    return out
