"""KITTI odometry: `image_0/` (or `image_l/`) PNGs, `calib.txt` (P0, with or without the 'P0:' label), and
`poses.txt` (or `../../poses/XX.txt`), 3x4 camera-to-world per line; `times.txt` (seconds per frame), where
present, gives the timestamps, else the frame numbers do."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from dataparsers.readers.common import image_size, images_in, parse_floats
from dataparsers.stream import DataError, FrameRecord, FrameStream, check_pose, frame_number, intrinsics_from

IMAGE_FOLDERS = ("image_0", "image_l", "image_2")


def looks_like_kitti(root: Path) -> bool:
    return (root / "calib.txt").is_file() and any((root / f).is_dir() for f in IMAGE_FOLDERS)


def _read_p0(path: Path) -> np.ndarray:
    lines = [line.split() for line in path.read_text().splitlines() if line.strip()]
    if not lines:
        raise DataError(f"{path}: empty calibration file")
    first = next((line for line in lines if line[0] == "P0:"), lines[0])
    values = first[1:] if first[0].endswith(":") else first
    if len(values) != 12:
        raise DataError(f"{path}: P0 needs 12 numbers, found {len(values)}")
    return np.array(parse_floats(values, str(path))).reshape(3, 4)


def _poses_file(root: Path) -> Optional[Path]:
    for candidate in (root / "poses.txt", root.parent.parent / "poses" / f"{root.name}.txt"):
        if candidate.is_file():
            return candidate
    return None


def _read_times(path: Path, count: int) -> Optional[np.ndarray]:
    """KITTI's times.txt (seconds per frame number, one a line), or None where the sequence has none."""
    if not path.is_file():
        return None
    times = np.array(parse_floats(path.read_text().split(), str(path)))
    if len(times) == 0 or np.any(np.diff(times) <= 0):
        raise DataError(f"{path}: expected one increasing time in seconds per frame")
    return times


def read_kitti(root: Path) -> FrameStream:
    root = Path(root)
    folder = next(root / f for f in IMAGE_FOLDERS if (root / f).is_dir())
    images = sorted(images_in(folder), key=frame_number)
    if not images:
        raise DataError(f"{folder}: no images")
    P0 = _read_p0(root / "calib.txt")
    width, height = image_size(images[0])
    intr = intrinsics_from(root / "calib.txt", width, height, P0[0, 0], P0[1, 1], P0[0, 2], P0[1, 2])
    poses_path = _poses_file(root)
    poses = None
    if poses_path is not None:
        rows = [line.split() for line in poses_path.read_text().splitlines() if line.strip()]
        if any(len(r) != 12 for r in rows):
            raise DataError(f"{poses_path}: every line must hold 12 numbers (a 3x4 camera-to-world)")
        poses = np.array([parse_floats(r, str(poses_path)) for r in rows]).reshape(-1, 3, 4)
    times = _read_times(root / "times.txt", len(images))
    records = []
    for image in images:
        number = frame_number(image)
        pose = None
        if poses is not None:
            if number >= len(poses):
                raise DataError(f"{image}: frame {number} has no line in {poses_path}")
            pose = check_pose(np.vstack([poses[number], [0, 0, 0, 1]]), f"{poses_path} line {number + 1}")
        if times is not None and number >= len(times):
            raise DataError(f"{image}: frame {number} has no line in {root / 'times.txt'}")
        records.append(FrameRecord(float(number) if times is None else float(times[number]), image, None, pose))
    return FrameStream(name=root.name, root=root, records=records, native_intrinsics=intr)
