"""An analytic scene (a ball in front of a wall, a camera drifting sideways) and an operator that returns each
patch's true reprojection in it: tracker tests where any error left is the tracker's, not the correspondences'."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.correspondence import FrameImage, KLTOperator

INTRINSICS = np.array([250.0, 250.0, 160.0, 120.0])
W, H = 320, 240
BALL_CENTRE, BALL_RADIUS, WALL_Z = np.array([0.25, 0.05, 1.6]), 0.45, 3.0


def world_from_cam(k: int) -> np.ndarray:
    """A sideways drift of 7 mm a frame with a slow turn, as the benchmark rooms' starts."""
    a = np.radians(0.4 * k)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [0.007 * k, 0.0015 * k, 0.002 * k]
    return T


def _depth_along(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N,) distance along unit rays to the first surface: the ball, else the wall z = WALL_Z."""
    oc = origins - BALL_CENTRE
    b = (oc * directions).sum(1)
    c = (oc * oc).sum(1) - BALL_RADIUS**2
    disc = b * b - c
    ball = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    wall = (WALL_Z - origins[:, 2]) / directions[:, 2]
    return np.where((ball > 0) & (ball < wall), ball, wall)


def _rays(uv: np.ndarray, world_from_cam: np.ndarray):
    fx, fy, cx, cy = INTRINSICS
    d_cam = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))], 1)
    z_per_unit = 1.0 / np.linalg.norm(d_cam, axis=1)  # z of a unit-length step along the ray
    d = d_cam * z_per_unit[:, None] @ world_from_cam[:3, :3].T
    return np.repeat(world_from_cam[None, :3, 3], len(uv), 0), d, z_per_unit


def true_z(uv: np.ndarray, frame: int) -> np.ndarray:
    origins, directions, z_per_unit = _rays(uv, world_from_cam(frame))
    return _depth_along(origins, directions) * z_per_unit


def correction(Y, intrinsics, uv, uv_reprojected, w, h, valid=True):
    """(delta (M, 2), weight (M, 2)) for the points Y (M, 3+) in the target camera: their projection minus the
    operator's starting guess, weight 1 where valid, in front and inside the w x h image."""
    fx, fy, cx, cy = intrinsics[:4]
    q = np.stack([fx * Y[:, 0] / Y[:, 2] + cx, fy * Y[:, 1] / Y[:, 2] + cy], 1)
    inside = valid & (Y[:, 2] > 0.1) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    guess = np.where(np.isfinite(uv_reprojected), uv_reprojected, uv)
    return np.where(inside[:, None], q - guess, 0.0), np.repeat(inside[:, None], 2, 1).astype(float)


@dataclass
class _Frame(FrameImage):
    index: int = -1


class ExactOperator(KLTOperator):
    """Each patch centre's true reprojection, weight 1 where it lands in the target image."""

    def __init__(self):
        super().__init__(warp=False)  # it measures no windows, so it is given no Jacobians
        self.frames = 0

    def prepare(self, image_rgb):
        frame = _Frame(grey=super().prepare(image_rgb).grey, index=self.frames)
        self.frames += 1
        return frame

    def correct(self, sources, targets, uv_source, uv_reprojected, guided=False):
        delta, weight = np.zeros_like(uv_source), np.zeros_like(uv_source)
        for p, (a, b) in enumerate(zip(sources, targets)):
            origins, directions, _ = _rays(uv_source[p], world_from_cam(a.index))
            X = origins + directions * _depth_along(origins, directions)[:, None]
            Y = (X - world_from_cam(b.index)[:3, 3]) @ world_from_cam(b.index)[:3, :3]
            delta[p], weight[p] = correction(Y, INTRINSICS, uv_source[p], uv_reprojected[p], W, H)
        return delta, weight
