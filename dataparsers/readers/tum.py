"""TUM RGB-D: `rgb.txt`, `depth.txt`, `groundtruth.txt` (timestamp tx ty tz qx qy qz qw), associated by nearest
timestamp; fr1/fr2/fr3 intrinsics and distortion from the sequence's name; depth scale 5000."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import numpy as np

from dataparsers.readers.common import image_size, nearest_stamps, parse_floats, read_table
from dataparsers.stream import DataError, FrameRecord, FrameStream, Intrinsics, check_pose

LOGGER = logging.getLogger(__name__)

TUM_CAMERAS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": (520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": (535.4, 539.2, 320.1, 247.6, None),
}
ASSOCIATION_TOLERANCE = 0.02
"""Seconds: a depth image or a ground-truth pose further than this from a colour frame is not associated."""


def looks_like_tum(root: Path) -> bool:
    return (root / "rgb.txt").is_file()


def quaternion_to_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    q = np.array([qw, qx, qy, qz], np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("quaternion of zero or non-finite norm")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _camera_for(root: Path) -> tuple[float, float, float, float, Optional[tuple]]:
    for key, camera in TUM_CAMERAS.items():
        if key in root.name or key.replace("freiburg", "fr") in root.name:
            return camera
    raise DataError(
        f"{root}: cannot tell the TUM camera (fr1/fr2/fr3) from the folder's name; name it like "
        "rgbd_dataset_freiburg1_xyz"
    )


def read_tum(root: Path) -> FrameStream:
    root = Path(root)
    rgb_path = root / "rgb.txt"
    rows = read_table(rgb_path, 2, "timestamp and image path per line")
    if not rows:
        raise DataError(f"{rgb_path}: lists no frames")
    stamps = np.array([parse_floats([r[0]], f"{rgb_path}")[0] for r in rows])
    depth_rows = read_table(root / "depth.txt", 2, "timestamp and depth path") if (root / "depth.txt").is_file() else []
    depth_stamps = np.array([float(r[0]) for r in depth_rows]) if depth_rows else np.zeros(0)
    gt_path = root / "groundtruth.txt"
    gt_rows = read_table(gt_path, 8, "timestamp tx ty tz qx qy qz qw") if gt_path.is_file() else []
    gt = np.array([parse_floats(r, str(gt_path)) for r in gt_rows]) if gt_rows else np.zeros((0, 8))
    if len(gt) and np.any(np.diff(gt[:, 0]) < 0):
        raise DataError(f"{gt_path}: timestamps out of order")
    fx, fy, cx, cy, distortion = _camera_for(root)
    records = []
    gt_of = nearest_stamps(gt[:, 0], stamps, ASSOCIATION_TOLERANCE)
    depth_of = nearest_stamps(depth_stamps, stamps, ASSOCIATION_TOLERANCE)
    for (stamp_text, rel), stamp, g, d in zip(rows, stamps, gt_of, depth_of):
        pose = None
        if g >= 0:
            tx, ty, tz, qx, qy, qz, qw = gt[g, 1:]
            matrix = np.eye(4)
            try:
                matrix[:3, :3] = quaternion_to_matrix(qx, qy, qz, qw)
            except ValueError as err:
                raise DataError(f"{gt_path}: pose at {gt[g, 0]}: {err}") from None
            matrix[:3, 3] = (tx, ty, tz)
            pose = check_pose(matrix, f"{gt_path} at timestamp {gt[g, 0]}")
        depth = root / depth_rows[d][1] if d >= 0 else None
        records.append(FrameRecord(float(stamp), root / rel, depth, pose))
    width, height = image_size(records[0].image_path)
    intr = Intrinsics(640, 480, fx, fy, cx, cy, distortion).resized(width, height)
    return FrameStream(
        name=root.name, root=root, records=records, native_intrinsics=intr, depth_scale=5000.0,
    )
