"""The aligned position error of a trajectory split by time scale: a smooth part (a drift, what a map that never sees
a place again can hardly observe) and the rest (the frame-to-frame jitter of the tracker's estimates).

The estimate is Sim(3)-aligned to the ground truth over every frame (as the ATE); its error vectors, in frame order,
are low-passed by a Gaussian of `sigma_frames`; the smooth part is that low-pass, the rest what is left. Their RMS do
not add in squares exactly (the two parts are not orthogonal over a finite trajectory), but each tells how much of the
ATE lives at its time scale."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from jaxtyping import Float
from scipy.ndimage import gaussian_filter1d

from tracker.trajectory_error import umeyama


@dataclass(frozen=True)
class ErrorSplit:
    """RMS of the aligned position error (ground-truth units): all of it, its smooth part and the rest."""

    all: float
    smooth: float
    rest: float
    sigma_frames: float


def split_position_error(estimate_world_from_cam: Float[np.ndarray, "N 4 4"],
                         gt_world_from_cam: Float[np.ndarray, "N 4 4"], sigma_frames: float = 10.0) -> ErrorSplit:
    """The split (above) of consecutive frames' estimates against their ground truth; every pose must be finite."""
    est = np.asarray(estimate_world_from_cam, np.float64)
    gt = np.asarray(gt_world_from_cam, np.float64)
    if est.shape != gt.shape or len(est) < 3:
        raise ValueError(f"need as many estimates as ground-truth poses, at least 3: got {est.shape} and {gt.shape}")
    if not (np.isfinite(est).all() and np.isfinite(gt).all()):
        raise ValueError("the error split needs a finite pose for every frame")
    if sigma_frames <= 0:
        raise ValueError(f"sigma_frames must be positive, got {sigma_frames}")
    error = umeyama(est[:, :3, 3], gt[:, :3, 3]).points(est[:, :3, 3]) - gt[:, :3, 3]  # (N, 3)
    smooth = gaussian_filter1d(error, sigma_frames, axis=0, mode="nearest")  # (N, 3)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt((x**2).sum(axis=1).mean()))

    return ErrorSplit(rms(error), rms(smooth), rms(error - smooth), float(sigma_frames))
