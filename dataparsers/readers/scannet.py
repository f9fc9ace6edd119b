"""ScanNet as exported by its SensReader: `color/N.jpg`, `depth/N.png` (mm), `pose/N.txt` (camera-to-world; some
inf/NaN, which are masked with a logged message), `intrinsic/intrinsic_color.txt`."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from dataparsers.readers.common import image_size, images_in
from dataparsers.stream import DataError, FrameRecord, FrameStream, check_pose, frame_number, intrinsics_from, read_numbers

LOGGER = logging.getLogger(__name__)


def looks_like_scannet(root: Path) -> bool:
    return (root / "color").is_dir() and (root / "intrinsic").is_dir()


def read_scannet(root: Path) -> FrameStream:
    root = Path(root)
    images = sorted(images_in(root / "color"), key=frame_number)
    if not images:
        raise DataError(f"{root / 'color'}: no images")
    K = read_numbers(root / "intrinsic" / "intrinsic_color.txt", (16, 9))
    K = K.reshape(4, 4)[:3, :3] if len(K) == 16 else K.reshape(3, 3)
    width, height = image_size(images[0])
    intr = intrinsics_from(root / "intrinsic" / "intrinsic_color.txt", width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    records, masked = [], []
    for image in images:
        number = frame_number(image)
        pose_path = root / "pose" / f"{number}.txt"
        pose = None
        if pose_path.is_file():
            values = np.array(read_numbers(pose_path, (16,)) if _finite_file(pose_path) else [np.nan] * 16)
            if np.all(np.isfinite(values)):
                pose = check_pose(values.reshape(4, 4), str(pose_path))
            else:
                masked.append(number)
        depth = root / "depth" / f"{number}.png"
        records.append(FrameRecord(float(number), image, depth if depth.is_file() else None, pose))
    if masked:
        LOGGER.warning("%s: %d frames have invalid (inf/NaN) ground-truth poses, masked: %s", root, len(masked),
                       masked[:10])
    return FrameStream(name=root.name, root=root, records=records, native_intrinsics=intr, depth_scale=1000.0)


def _finite_file(path: Path) -> bool:
    """ScanNet writes '-inf' into the pose files of frames its tracker lost."""
    text = path.read_text().lower()
    return "inf" not in text and "nan" not in text
