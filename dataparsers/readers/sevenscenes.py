"""Microsoft 7-Scenes: `seq-XX/frame-%06d.color.png|jpg`, `.depth.png` (mm; 0 and 65535 invalid), `.pose.txt`
(camera-to-world), and the flat layout of one sequence with `camera-intrinsics.txt`."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from dataparsers.readers.common import image_size
from dataparsers.stream import DataError, FrameRecord, FrameStream, Intrinsics, check_pose, intrinsics_from, read_numbers

NOMINAL = dict(fx=585.0, fy=585.0, cx=320.0, cy=240.0)
_COLOR = re.compile(r"^frame-(\d+)\.color\.(png|jpg)$")


def _colour_images(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if _COLOR.match(p.name)), key=lambda p: int(_COLOR.match(p.name)[1]))


def looks_like_sevenscenes(root: Path) -> bool:
    if not root.is_dir():
        return False
    return bool(_colour_images(root)) or any(p.is_dir() and p.name.startswith("seq-") for p in root.iterdir())


def read_sevenscenes(root: Path) -> FrameStream:
    root = Path(root)
    folder = root
    if not _colour_images(root):
        seqs = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("seq-"))
        if len(seqs) != 1:
            names = ", ".join(p.name for p in seqs) or "none"
            raise DataError(f"{root}: pick one sequence folder (found {names})")
        folder = seqs[0]
    images = _colour_images(folder)
    if not images:
        raise DataError(f"{folder}: no frame-XXXXXX.color.png|jpg images")
    width, height = image_size(images[0])
    K_path = next((p for p in (folder / "camera-intrinsics.txt", root / "camera-intrinsics.txt") if p.is_file()), None)
    if K_path is not None:
        K = read_numbers(K_path, (9,)).reshape(3, 3)
        intr = intrinsics_from(K_path, width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    else:
        intr = Intrinsics(640, 480, **NOMINAL).resized(width, height)
    records = []
    for image in images:
        number = int(_COLOR.match(image.name)[1])
        stem = folder / f"frame-{number:06d}"
        pose_path = stem.with_name(stem.name + ".pose.txt")
        pose = None
        if pose_path.is_file():
            pose = check_pose(read_numbers(pose_path, (16,)).reshape(4, 4), str(pose_path))
        depth = stem.with_name(stem.name + ".depth.png")
        records.append(FrameRecord(float(number), image, depth if depth.is_file() else None, pose))
    return FrameStream(
        name=folder.name, root=root, records=records, native_intrinsics=intr,
        depth_scale=1000.0, invalid_depth_values=(0, 65535),
    )
