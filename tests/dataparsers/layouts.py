"""Writes tiny copies of a synthetic sequence in every dataset layout the project reads (test fixtures)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

TUM_T0 = 1305031102.175304


def load_source(replica: Path):
    cam = json.loads((replica / "cam.json").read_text())
    poses = np.loadtxt(replica / "traj.txt").reshape(-1, 4, 4)
    images = [cv2.imread(str(p)) for p in sorted((replica / "results").glob("frame*.jpg"))]
    depths = [
        cv2.imread(str(p), cv2.IMREAD_ANYDEPTH) / cam["depth_scale"]
        for p in sorted((replica / "results").glob("depth*.png"))
    ]
    return cam, poses, images, depths


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(qx, qy, qz, qw) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


def make_tum(src: Path, dst: Path) -> Path:
    cam, poses, images, depths = load_source(src)
    root = dst / "rgbd_dataset_freiburg3_tiny"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, dep, gt = ["# color images"], ["# depth maps"], ["# timestamp tx ty tz qx qy qz qw"]
    for i, (image, depth, pose) in enumerate(zip(images, depths, poses)):
        t = TUM_T0 + i * 0.0333
        cv2.imwrite(str(root / f"rgb/{t:.6f}.png"), image)
        cv2.imwrite(str(root / f"depth/{t + 0.004:.6f}.png"), (depth * 5000).astype(np.uint16))
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
        q = rotation_to_quaternion(pose[:3, :3])
        gt.append(f"{t + 0.003:.4f} " + " ".join(f"{v:.9f}" for v in [*pose[:3, 3], *q]))
    for name, lines in (("rgb.txt", rgb), ("depth.txt", dep), ("groundtruth.txt", gt)):
        (root / name).write_text("\n".join(lines) + "\n")
    return root


def make_scannet(src: Path, dst: Path) -> Path:
    cam, poses, images, depths = load_source(src)
    root = dst / "scene0000_00"
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True)
    K = np.eye(4)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = cam["fx"], cam["fy"], cam["cx"], cam["cy"]
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", K)
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", K)
    for i, (image, depth, pose) in enumerate(zip(images, depths, poses)):
        cv2.imwrite(str(root / f"color/{i}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 100])
        cv2.imwrite(str(root / f"depth/{i}.png"), (depth * 1000).astype(np.uint16))
        np.savetxt(root / f"pose/{i}.txt", pose)
    return root


def make_sevenscenes(src: Path, dst: Path) -> Path:
    cam, poses, images, depths = load_source(src)
    root = dst / "chess"
    seq = root / "seq-01"
    seq.mkdir(parents=True)
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    np.savetxt(seq / "camera-intrinsics.txt", K)
    for i, (image, depth, pose) in enumerate(zip(images, depths, poses)):
        cv2.imwrite(str(seq / f"frame-{i + 100:06d}.color.png"), image)
        cv2.imwrite(str(seq / f"frame-{i + 100:06d}.depth.png"), (depth * 1000).astype(np.uint16))
        np.savetxt(seq / f"frame-{i + 100:06d}.pose.txt", pose)
    return root


def make_kitti(src: Path, dst: Path) -> Path:
    cam, poses, images, _ = load_source(src)
    root = dst / "00"
    (root / "image_0").mkdir(parents=True)
    P0 = [cam["fx"], 0, cam["cx"], 0, 0, cam["fy"], cam["cy"], 0, 0, 0, 1, 0]
    (root / "calib.txt").write_text("P0: " + " ".join(f"{v:.6e}" for v in P0) + "\nP1: " + " ".join(["0"] * 12) + "\n")
    for i, image in enumerate(images):
        cv2.imwrite(str(root / f"image_0/{i:06d}.png"), cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    np.savetxt(root / "poses.txt", poses[:, :3, :].reshape(len(poses), 12))
    return root


def make_images(src: Path, dst: Path) -> Path:
    cam, _, images, _ = load_source(src)
    root = dst / "my_video_frames"
    root.mkdir(parents=True)
    for i, image in enumerate(images):
        cv2.imwrite(str(root / f"img_{i * 5:04d}.png"), image)
    (root / "calib.txt").write_text(f"{cam['fx']} {cam['fy']} {cam['cx']} {cam['cy']}\n")
    return root


def make_replica(src: Path, dst: Path) -> Path:
    root = dst / "room0"
    shutil.copytree(src, root)
    return root


LAYOUTS = {
    "replica": make_replica,
    "tum": make_tum,
    "scannet": make_scannet,
    "7scenes": make_sevenscenes,
    "kitti": make_kitti,
    "images": make_images,
}
