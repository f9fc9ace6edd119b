"""The similarity that takes the tracker's (or dataset's) world into the NeRF's normalised world, and back."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCENE_TRANSFORM = "scene_transform.json"
"""The run directory's file of the transform (written when mapping fixes it from the first keyframes)."""


@dataclass(frozen=True)
class SceneTransform:
    """nerf_from_world: x_nerf = scale * (rotation @ x_world + translation)."""

    rotation: np.ndarray
    """(3, 3)"""
    translation: np.ndarray
    """(3,)"""
    scale: float

    def matrix(self) -> np.ndarray:
        """(4, 4) similarity nerf_from_world."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.scale * self.translation
        return out

    def poses_to_nerf(self, world_from_cam: np.ndarray) -> np.ndarray:
        """(N, 4, 4) camera-to-world in the source world -> camera-to-world (rigid) in the NeRF's world."""
        out = np.array(world_from_cam, dtype=np.float64, copy=True)
        out[..., :3, :3] = self.rotation @ out[..., :3, :3]
        out[..., :3, 3] = self.points_to_nerf(out[..., :3, 3])
        return out

    def poses_from_nerf(self, nerf_from_cam: np.ndarray) -> np.ndarray:
        """Inverse of `poses_to_nerf`."""
        out = np.array(nerf_from_cam, dtype=np.float64, copy=True)
        out[..., :3, :3] = self.rotation.T @ out[..., :3, :3]
        out[..., :3, 3] = (out[..., :3, 3] / self.scale - self.translation) @ self.rotation
        return out

    def points_to_nerf(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in the source world -> the NeRF's world."""
        return self.scale * (points @ self.rotation.T + self.translation)

    def points_from_nerf(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in the NeRF's world -> the source world (for meshes)."""
        return (points / self.scale - self.translation) @ self.rotation

    def save(self, path: Path) -> None:
        data = {"rotation": self.rotation.tolist(), "translation": self.translation.tolist(), "scale": self.scale}
        Path(path).write_text(json.dumps(data, indent=2) + "\n")

    @staticmethod
    def load(path: Path) -> "SceneTransform":
        data = json.loads(Path(path).read_text())
        return SceneTransform(np.array(data["rotation"]), np.array(data["translation"]), float(data["scale"]))

    @staticmethod
    def from_cameras(world_from_cam_cv: np.ndarray, scene_extent: float | None = None,
                     rotation: np.ndarray | None = None) -> "SceneTransform":
        """Centres the cameras, turns the world by `rotation` (3, 3) (None: the mean camera up vector, OpenCV -y, to
        +z) and scales so that the cameras and the scene extent (a rough scene radius, e.g. median depth, in source
        units) fit in the unit box."""
        positions = world_from_cam_cv[:, :3, 3]
        centre = positions.mean(0)
        if rotation is None:
            rotation = rotation_between(cameras_up(world_from_cam_cv), np.array([0.0, 0.0, 1.0]))
        radius = float(np.abs((positions - centre) @ rotation.T).max()) if len(positions) > 1 else 0.0
        if scene_extent is not None:
            radius = max(radius, float(scene_extent))
        scale = 1.0 / max(radius, 1e-3)
        return SceneTransform(rotation, -rotation @ centre, scale)


def cameras_up(world_from_cam: np.ndarray) -> np.ndarray:
    """(3,) the mean up direction (OpenCV's -y) of cameras world_from_cam (N, 4, 4), unit."""
    up = -np.asarray(world_from_cam, np.float64)[:, :3, 1].mean(0)
    return up / max(float(np.linalg.norm(up)), 1e-9)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:  # opposite: turn half way about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)
