"""Trajectories in the TUM format: writing, reading and interpolating camera-to-world poses."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from tracker.trajectory import segment_starts


def rotation_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N, 4) unit quaternions (qx, qy, qz, qw), qw >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    return q * np.where(q[:, 3:] < 0, -1.0, 1.0)


def pose_fields(world_from_cam: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera-to-world -> (N, 7) TUM fields tx ty tz qx qy qz qw."""
    q = rotation_to_quaternion_xyzw(world_from_cam[:, :3, :3]) if len(world_from_cam) else np.zeros((0, 4))
    return np.concatenate([world_from_cam[:, :3, 3], q], axis=1)


def poses_from_fields(fields: np.ndarray) -> np.ndarray:
    """Inverse of `pose_fields`: (N, 7) tx ty tz qx qy qz qw -> (N, 4, 4)."""
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (len(fields), 1, 1))
    if len(fields):
        poses[:, :3, :3] = Rotation.from_quat(fields[:, 3:7]).as_matrix()
        poses[:, :3, 3] = fields[:, :3]
    return poses


def interpolate_world_from_cam(a: np.ndarray, b: np.ndarray, fraction) -> np.ndarray:
    """Camera poses `fraction` of the way from a to b (world_from_cam, (..., 4, 4) each, fraction broadcast over the
    leading axes): the rotation by spherical interpolation (the shorter way round), the camera centre linearly.
    Rodrigues' formulas in numpy (the tracker calls this per frame, where scipy's per-call cost dominated); relative
    rotations within 0.1 rad of a half turn go through scipy."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    shape = np.broadcast_shapes(a.shape[:-2], b.shape[:-2], np.shape(fraction))
    a, b = np.broadcast_to(a, shape + (4, 4)).reshape(-1, 4, 4), np.broadcast_to(b, shape + (4, 4)).reshape(-1, 4, 4)
    f = np.broadcast_to(np.asarray(fraction, np.float64), shape).reshape(-1)
    Ra = a[:, :3, :3]
    D = np.swapaxes(Ra, 1, 2) @ b[:, :3, :3]  # a -> b, in a's frame
    angle = np.arccos(np.clip((np.trace(D, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
    vee = np.stack([D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]], -1) / 2  # sin * axis
    sin = np.sin(angle)
    scale = np.where(angle < 1e-8, 1.0, angle / np.where(sin > 1e-12, sin, 1.0))
    rotvec = vee * scale[:, None]
    near_half_turn = angle > np.pi - 0.1
    if near_half_turn.any():
        from scipy.spatial.transform import Rotation

        rotvec[near_half_turn] = Rotation.from_matrix(D[near_half_turn]).as_rotvec()
    w = rotvec * f[:, None]
    theta = np.linalg.norm(w, axis=-1)
    K = np.zeros((len(f), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    safe = np.where(theta > 1e-8, theta, 1.0)
    c1 = np.where(theta > 1e-8, np.sin(theta) / safe, 1.0)
    c2 = np.where(theta > 1e-8, (1 - np.cos(theta)) / safe**2, 0.5)
    step = np.eye(3) + c1[:, None, None] * K + c2[:, None, None] * (K @ K)
    out = np.tile(np.eye(4), (len(f), 1, 1))
    out[:, :3, :3] = Ra @ step
    out[:, :3, 3] = (1 - f)[:, None] * a[:, :3, 3] + f[:, None] * b[:, :3, 3]
    return out.reshape(shape + (4, 4))


LOST_PREFIX = "# tracking lost (poses coasted) at timestamps:"
"""The comment line of a TUM file that lists the frames whose tracking was lost."""
REINITIALISED_PREFIX = "# re-initialised (a new origin and scale, not joined to the frames before) at timestamps:"
"""The comment line of a TUM file that lists the frames where a re-initialised segment starts."""


def write_tum(path: Path, timestamps: np.ndarray, world_from_cam: np.ndarray,
              lost: Optional[np.ndarray] = None, segment: Optional[np.ndarray] = None) -> None:
    """TUM format: `timestamp tx ty tz qx qy qz qw` per line, camera-to-world. Lost frames (`lost`, (N,) bool) and
    the first frame of each re-initialised segment (where `segment`, (N,) int, rises) are listed in comment lines
    at the top (readers of the format skip '#' lines)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    if lost is not None and lost.any():
        lines.append(LOST_PREFIX + " " + " ".join(f"{t:.6f}" for t in timestamps[lost]))
    starts = segment_starts(segment) if segment is not None else []
    if len(starts):
        lines.append(REINITIALISED_PREFIX + " " + " ".join(f"{t:.6f}" for t in np.asarray(timestamps)[starts]))
    for t, fields in zip(timestamps, pose_fields(world_from_cam)):
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in fields))
    write_lines_atomically(path, lines)


def write_lines_atomically(path: Path, lines: list[str]) -> None:
    """Writes the lines to a temporary file beside `path`, then renames it: a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("\n".join(lines) + ("\n" if lines else ""))
    tmp.replace(path)


def read_lost_timestamps(path: Path) -> np.ndarray:
    """The timestamps that `write_tum` listed as lost in a TUM file (empty where none were)."""
    return _listed_timestamps(path, LOST_PREFIX)


def read_reinitialised_timestamps(path: Path) -> np.ndarray:
    """The timestamps where `write_tum` listed a re-initialised segment's start in a TUM file (empty where none)."""
    return _listed_timestamps(path, REINITIALISED_PREFIX)


def _listed_timestamps(path: Path, prefix: str) -> np.ndarray:
    with open(path) as lines:  # only the comment lines at the top are read
        for line in lines:
            if line.startswith(prefix):
                return np.array([float(t) for t in line[len(prefix):].split()])
            if not line.startswith("#"):
                break
    return np.zeros(0)


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(N,) timestamps and (N, 4, 4) camera-to-world of a TUM file ('#' lines skipped)."""
    rows = np.loadtxt(path, comments="#", ndmin=2)
    if rows.size == 0:
        return np.zeros(0), np.zeros((0, 4, 4))
    if rows.shape[1] != 8:
        raise ValueError(f"{path}: expected 8 columns (timestamp tx ty tz qx qy qz qw), got {rows.shape[1]}")
    return rows[:, 0], poses_from_fields(rows[:, 1:8])
