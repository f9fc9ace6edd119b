"""A plain folder of images, or a video file, with a calibration file `fx fy cx cy [k1 k2 p1 p2 [k3]]`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional


from dataparsers.readers.common import image_size, images_in
from dataparsers.stream import DataError, FrameRecord, FrameStream, Intrinsics, intrinsics_from, read_numbers

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
CALIBRATION_NAMES = ("calib.txt", "calibration.txt", "intrinsics.txt")


def find_calibration(path: Path) -> Optional[Path]:
    folder = path if path.is_dir() else path.parent
    candidates = [] if path.is_dir() else [path.with_suffix(".txt")]
    candidates += [folder / name for name in CALIBRATION_NAMES]
    return next((c for c in candidates if c.is_file()), None)


def looks_like_images(root: Path) -> bool:
    if root.is_file():
        return root.suffix.lower() in VIDEO_SUFFIXES
    return root.is_dir() and bool(images_in(root))


def read_calibration(path: Path, width: int, height: int) -> Intrinsics:
    values = read_numbers(path, (4, 8, 9))
    fx, fy, cx, cy = values[:4]
    distortion = tuple(float(v) for v in values[4:]) or None
    return intrinsics_from(path, width, height, fx, fy, cx, cy, distortion)


GUESSED_FOV_DEGREES = 65.0
"""The horizontal field of view of the calibration the missing-calibration message proposes (a phone's main camera)."""


def missing_calibration(root: Path, width: int, height: int) -> DataError:
    """The error for frames without a calibration: how to give one, and a field-of-view guess to start from."""
    import math

    f = width / (2 * math.tan(math.radians(GUESSED_FOV_DEGREES) / 2))
    return DataError(
        f"{root}: no calibration file. Put a calib.txt beside the frames (one line, in pixels: fx fy cx cy "
        f"[k1 k2 p1 p2 [k3]]) or give --calibration FILE. OpenCV's calibrateCamera on a chessboard gives one; "
        f"for a first try, a {width}x{height} camera with a {GUESSED_FOV_DEGREES:.0f} degree horizontal field of "
        f"view is: {f:.1f} {f:.1f} {width / 2:.1f} {height / 2:.1f}"
    )


def read_images(root: Path, calibration: Optional[Path] = None) -> FrameStream:
    root = Path(root)
    calibration = calibration or find_calibration(root)
    if root.is_file():
        return _read_video(root, calibration)
    images = images_in(root)
    if not images:
        raise DataError(f"{root}: no images")
    width, height = image_size(images[0])
    if calibration is None:
        raise missing_calibration(root, width, height)
    numbers = [_number_or_none(p) for p in images]
    use_numbers = all(n is not None for n in numbers) and len(set(numbers)) == len(numbers)
    if use_numbers:
        order = sorted(range(len(images)), key=lambda i: numbers[i])
        records = [FrameRecord(float(numbers[i]), images[i]) for i in order]
    else:
        records = [FrameRecord(float(i), p) for i, p in enumerate(images)]
    return FrameStream(
        name=root.name, root=root, records=records, native_intrinsics=read_calibration(calibration, width, height)
    )


def _number_or_none(path: Path) -> Optional[int]:
    import re

    digits = re.findall(r"\d+", path.stem)
    return int(digits[-1]) if digits else None


def _read_video(path: Path, calibration: Optional[Path]) -> FrameStream:
    """A video's frames at their presentation times in seconds (PyAV), so that a variable frame rate is kept."""
    from dataparsers.video import index_video

    index = index_video(path)
    if calibration is None:
        raise missing_calibration(path, index.width, index.height)
    records = [FrameRecord(float(t), path, video_index=i) for i, t in enumerate(index.seconds)]
    return FrameStream(
        name=path.stem, root=path, records=records,
        native_intrinsics=read_calibration(calibration, index.width, index.height),
    )
