"""Trajectory error: similarity transforms and the absolute trajectory error after a Sim(3) alignment (evo's Umeyama, as
`evo_ape -as`). The one ATE of the project: `nerfvo-track --gt`, `nerfvo-eval` and the benchmarks use it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import Float


@dataclass(frozen=True)
class Sim3:
    """target = scale * rotation @ source + translation."""

    rotation: Float[np.ndarray, "3 3"]
    translation: Float[np.ndarray, "3"]
    scale: float

    @staticmethod
    def identity() -> "Sim3":
        return Sim3(np.eye(3), np.zeros(3), 1.0)

    def points(self, p: Float[np.ndarray, "N 3"]) -> Float[np.ndarray, "N 3"]:
        return self.scale * np.asarray(p) @ self.rotation.T + self.translation

    def poses(self, world_from_cam: Float[np.ndarray, "N 4 4"]) -> Float[np.ndarray, "N 4 4"]:
        """Camera-to-world poses carried into the target world (rigid: the scale moves positions only)."""
        out = np.array(world_from_cam, dtype=np.float64, copy=True)
        out[:, :3, :3] = self.rotation @ out[:, :3, :3]
        out[:, :3, 3] = self.points(out[:, :3, 3])
        return out

    def inverse(self) -> "Sim3":
        rotation = self.rotation.T
        return Sim3(rotation, -rotation @ self.translation / self.scale, 1.0 / self.scale)

    def matrix(self) -> Float[np.ndarray, "4 4"]:
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out


def umeyama(source: Float[np.ndarray, "N 3"], target: Float[np.ndarray, "N 3"], with_scale: bool = True) -> Sim3:
    """The least-squares similarity taking source points to target points (evo's Umeyama)."""
    from evo.core.geometry import umeyama_alignment

    rotation, translation, scale = umeyama_alignment(np.asarray(source).T, np.asarray(target).T, with_scale)
    return Sim3(rotation, translation, float(scale))


@dataclass(frozen=True)
class ATE:
    """Absolute trajectory error (translation, in the ground truth's units) after aligning the estimate to it."""

    rmse: float
    mean: float
    median: float
    max: float
    frames: int
    alignment: Sim3
    """estimate world -> ground-truth world"""

    def as_dict(self) -> dict:
        return {"rmse": self.rmse, "mean": self.mean, "median": self.median, "max": self.max, "frames": self.frames,
                "scale": self.alignment.scale}


def ate(estimate_world_from_cam: Float[np.ndarray, "N 4 4"], gt_world_from_cam: Float[np.ndarray, "N 4 4"],
        with_scale: bool = True) -> ATE:
    """ATE over the frames where both poses are finite (at least 3), after a Sim(3) (or SE(3)) Umeyama alignment of
    the camera positions."""
    est = np.asarray(estimate_world_from_cam, np.float64)
    gt = np.asarray(gt_world_from_cam, np.float64)
    valid = np.all(np.isfinite(est.reshape(len(est), -1)), 1) & np.all(np.isfinite(gt.reshape(len(gt), -1)), 1)
    if valid.sum() < 3:
        raise ValueError(f"ATE needs at least 3 frames with both poses, got {int(valid.sum())}")
    alignment = umeyama(est[valid, :3, 3], gt[valid, :3, 3], with_scale)
    errors = np.linalg.norm(alignment.points(est[valid, :3, 3]) - gt[valid, :3, 3], axis=1)
    return ATE(float(np.sqrt(np.mean(errors**2))), float(errors.mean()), float(np.median(errors)),
               float(errors.max()), int(valid.sum()), alignment)


def rotation_angles_deg(estimate_rotations: Float[np.ndarray, "N 3 3"], gt_rotations: Float[np.ndarray, "N 3 3"]
                        ) -> Float[np.ndarray, "N"]:
    """The angle between each estimated and true rotation (degrees), both in one frame."""
    diff = np.einsum("nji,njk->nik", gt_rotations, estimate_rotations)
    return np.degrees(np.arccos(np.clip((np.trace(diff, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def rotation_rms_deg(estimate_rotations: Float[np.ndarray, "N 3 3"], gt_rotations: Float[np.ndarray, "N 3 3"]
                     ) -> float:
    """RMS over the N pairs of `rotation_angles_deg`."""
    return float(np.sqrt(np.mean(rotation_angles_deg(estimate_rotations, gt_rotations) ** 2)))
