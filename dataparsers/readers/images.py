"""A plain folder of images, or a video file, with a calibration file `fx fy cx cy [k1 k2 p1 p2 [k3]]`."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Optional

from dataparsers.readers.common import image_size, images_in
from dataparsers.stream import (DataError, FrameRecord, FrameStream, Intrinsics, focal_from_fov, intrinsics_from,
                                read_numbers)

LOGGER = logging.getLogger(__name__)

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
    f = focal_from_fov(width, GUESSED_FOV_DEGREES)
    return DataError(
        f"{root}: no calibration file. Put a calib.txt beside the frames (one line, in pixels: fx fy cx cy "
        f"[k1 k2 p1 p2 [k3]]) or give --calibration FILE. OpenCV's calibrateCamera on a chessboard gives one; "
        f"for a first try, a {width}x{height} camera with a {GUESSED_FOV_DEGREES:.0f} degree horizontal field of "
        f"view is: {f:.1f} {f:.1f} {width / 2:.1f} {height / 2:.1f} (or give --fov {GUESSED_FOV_DEGREES:.0f})"
    )


FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
"""The diagonal of a 35 mm film frame, which EXIF's 35 mm-equivalent focal length refers to."""


def exif_focal_35mm(image: Path) -> Optional[float]:
    """EXIF's FocalLengthIn35mmFilm of an image (millimetres), None where it has none."""
    try:
        from PIL import Image

        with Image.open(image) as opened:
            value = opened.getexif().get_ifd(0x8769).get(0xA405)  # the Exif IFD's FocalLengthIn35mmFilm
    except (OSError, ValueError, SyntaxError):
        return None
    return float(value) if value else None


def guessed_intrinsics(root: Path, width: int, height: int, fov: Optional[float],
                       first_image: Optional[Path] = None) -> Intrinsics:
    """Intrinsics without a calibration file, said in a warning: from `fov` (horizontal degrees) where given, else
    from the first image's EXIF 35 mm-equivalent focal length; the principal point at the centre, no distortion.
    Raises `missing_calibration` where there is neither."""
    if fov is not None:
        if not 1.0 <= fov <= 179.0:
            raise DataError(f"{root}: --fov must be a horizontal field of view between 1 and 179 degrees, got {fov}")
        f = focal_from_fov(width, fov)
        source = f"--fov {fov:g} degrees"
    else:
        focal_35mm = exif_focal_35mm(first_image) if first_image is not None else None
        if focal_35mm is None:
            raise missing_calibration(root, width, height)
        f = focal_35mm / FULL_FRAME_DIAGONAL_MM * math.hypot(width, height)
        source = f"{first_image.name}'s EXIF focal length ({focal_35mm:g} mm in 35 mm terms)"
    LOGGER.warning("%s: no calibration file; intrinsics from %s: fx fy cx cy = %.1f %.1f %.1f %.1f, no distortion "
                   "(a guess: a calib.txt makes the poses and the map right)", root, source, f, f, width / 2,
                   height / 2)
    return Intrinsics(width, height, f, f, width / 2, height / 2)


def read_images(root: Path, calibration: Optional[Path] = None, fov: Optional[float] = None) -> FrameStream:
    """An image folder or a video; `fov` (horizontal degrees) stands in for a missing calibration file."""
    root = Path(root)
    calibration = calibration or find_calibration(root)
    if calibration is not None and fov is not None:
        LOGGER.warning("%s: the calibration %s is used; --fov %g is not", root, calibration, fov)
    if root.is_file():
        return _read_video(root, calibration, fov)
    images = images_in(root)
    if not images:
        raise DataError(f"{root}: no images")
    width, height = image_size(images[0])
    if calibration is None:
        intrinsics = guessed_intrinsics(root, width, height, fov, images[0])
    else:
        intrinsics = read_calibration(calibration, width, height)
    numbers = [_number_or_none(p) for p in images]
    use_numbers = all(n is not None for n in numbers) and len(set(numbers)) == len(numbers)
    if use_numbers:
        order = sorted(range(len(images)), key=lambda i: numbers[i])
        records = [FrameRecord(float(numbers[i]), images[i]) for i in order]
    else:
        records = [FrameRecord(float(i), p) for i, p in enumerate(images)]
    return FrameStream(name=root.name, root=root, records=records, native_intrinsics=intrinsics)


def _number_or_none(path: Path) -> Optional[int]:
    import re

    digits = re.findall(r"\d+", path.stem)
    return int(digits[-1]) if digits else None


def _read_video(path: Path, calibration: Optional[Path], fov: Optional[float]) -> FrameStream:
    """A video's frames at their presentation times in seconds (PyAV), so that a variable frame rate is kept."""
    from dataparsers.video import index_video

    index = index_video(path)
    if calibration is None:
        intrinsics = guessed_intrinsics(path, index.width, index.height, fov)
    else:
        intrinsics = read_calibration(calibration, index.width, index.height)
    records = [FrameRecord(float(t), path, video_index=i) for i, t in enumerate(index.seconds)]
    return FrameStream(name=path.stem, root=path, records=records, native_intrinsics=intrinsics)
