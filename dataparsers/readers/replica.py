"""Replica in the NICE-SLAM layout (also the synthetic generator's layout)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dataparsers.stream import DataError, FrameRecord, FrameStream, Intrinsics, check_pose, frame_number, intrinsics_from

REPLICA_INTRINSICS = Intrinsics(width=1200, height=680, fx=600.0, fy=600.0, cx=599.5, cy=339.5)
REPLICA_DEPTH_SCALE = 6553.5


def looks_like_replica(root: Path) -> bool:
    return (root / "results").is_dir() and (root / "traj.txt").is_file()


def _read_cam_json(path: Path) -> tuple[Intrinsics, float]:
    try:
        cam = json.loads(path.read_text())
        intr = intrinsics_from(path, cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"])
        return intr, float(cam.get("depth_scale", REPLICA_DEPTH_SCALE))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: not valid JSON ({err})") from None
    except KeyError as err:
        raise DataError(f"{path}: missing key {err} (needs width height fx fy cx cy)") from None
    except (TypeError, ValueError) as err:
        raise DataError(f"{path}: bad value ({err})") from None


def read_replica(root: Path) -> FrameStream:
    root = Path(root)
    traj_path = root / "traj.txt"
    results = root / "results"
    if not results.is_dir():
        raise DataError(f"{results}: folder missing (Replica layout needs results/frame%06d.jpg)")
    if not traj_path.is_file():
        raise DataError(f"{traj_path}: file missing (Replica layout needs traj.txt)")
    images = sorted(results.glob("frame*.jpg")) + sorted(results.glob("frame*.png"))
    images = sorted(images, key=frame_number)
    if not images:
        raise DataError(f"{results}: no frame*.jpg images")
    try:
        rows = [line.split() for line in traj_path.read_text().splitlines() if line.strip()]
        poses = np.array([[float(x) for x in row] for row in rows if len(row) == 16], np.float64)
    except (ValueError, UnicodeDecodeError) as err:
        raise DataError(f"{traj_path}: not 16 numbers per line ({err})") from None
    if len(poses) != len(rows):
        raise DataError(f"{traj_path}: every line must hold 16 numbers (a row-major 4x4 camera-to-world)")
    if len(poses) < len(images):
        raise DataError(f"{traj_path}: {len(poses)} poses for {len(images)} images")
    cam_json = root / "cam.json"
    intrinsics, depth_scale = (
        _read_cam_json(cam_json) if cam_json.is_file() else (REPLICA_INTRINSICS, REPLICA_DEPTH_SCALE)
    )
    records = []
    for image in images:
        number = frame_number(image)
        if number >= len(poses):
            raise DataError(f"{image}: frame {number} has no line in {traj_path}")
        pose = check_pose(poses[number].reshape(4, 4), f"{traj_path} line {number + 1}")
        depth = results / f"depth{number:06d}.png"
        records.append(
            FrameRecord(
                timestamp=float(number),
                image_path=image,
                depth_path=depth if depth.is_file() else None,
                gt_world_from_cam=pose,
            )
        )
    mesh = root / "mesh.ply"
    return FrameStream(
        name=root.name,
        root=root,
        records=records,
        native_intrinsics=intrinsics,
        depth_scale=depth_scale,
        gt_mesh_path=mesh if mesh.is_file() else None,
    )
