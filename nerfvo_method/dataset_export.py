"""`nerfvo-export-dataset --load-config RUN/config.yml --output-dir OUT`: a run's keyframes as a nerfstudio dataset,
so that any nerfstudio method trains from nerfvo's poses (`ns-train nerfacto --data OUT`).

    OUT/transforms.json        PINHOLE intrinsics, one frame per keyframe: file_path, transform_matrix (camera-to-world,
                               nerfstudio's OpenGL axes, the tracker's world and scale), depth_file_path where every
                               keyframe has a dense prior; applied_transform (identity: the tracker's world is kept);
                               ply_file_path
    OUT/images/frame_NNNNNN.png  the keyframe images (NNNNNN: the stream position)
    OUT/depth/frame_NNNNNN.png   the dense prior's z-depth, uint16 in thousandths of the tracker's unit
    OUT/sparse_pc.ply          the tracker's patches, in the world, coloured from their keyframes
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import tyro

from nerfvo_method.conventions import opencv_to_nerfstudio
from nerfvo_method.frontend.keyframe_files import read_keyframes, read_pose_table

DEPTH_SCALE = 1000.0
"""uint16 depth value per unit of the tracker's scale (nerfstudio's default depth_unit_scale_factor is 1e-3)."""


@dataclass
class ExportDatasetArgs:
    """Writes a run's keyframes, poses, dense priors and patches as a nerfstudio dataset (transforms.json)."""

    load_config: Path
    """The run's config.yml (the files beside it are read; the run need not be where it was made)."""
    output_dir: Path
    """Folder for the dataset (created)."""
    poses: Literal["refined", "tracking"] = "refined"
    """'refined': the poses after the joint pose optimisation (the last checkpoint's); 'tracking': the tracker's."""


def patch_points(keyframe) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) world points of a keyframe's patches with a finite positive depth, and their (P, 3) uint8 RGB colours."""
    fx, fy, cx, cy = np.asarray(keyframe.intrinsics, np.float64)[:4]
    uv, depth = np.asarray(keyframe.patch_uv, np.float64), np.asarray(keyframe.patch_depth, np.float64)
    ok = np.isfinite(depth) & (depth > 0) & np.all(np.isfinite(uv), axis=1)
    uv, depth = uv[ok], depth[ok]
    cam = np.stack([(uv[:, 0] - cx) / fx * depth, (uv[:, 1] - cy) / fy * depth, depth], 1)
    world = cam @ keyframe.world_from_cam[:3, :3].T + keyframe.world_from_cam[:3, 3]
    h, w = keyframe.image.shape[:2]
    px = np.clip(np.round(uv).astype(int), 0, [w - 1, h - 1])
    return world, keyframe.image[px[:, 1], px[:, 0]]


def export_dataset(run_dir: Path, out: Path, poses: str = "refined") -> Path:
    """Writes the dataset of the run in `run_dir` to `out`; returns the path of transforms.json."""
    import open3d as o3d

    run_dir, out = Path(run_dir), Path(out)
    try:
        keyframes = read_keyframes(run_dir)
    except (OSError, ValueError) as err:
        raise SystemExit(f"nerfvo-export-dataset: {run_dir}: no keyframes to export ({err})") from None
    if not keyframes:
        raise SystemExit(f"nerfvo-export-dataset: {run_dir / 'keyframes.txt'}: no keyframes")
    world_from_cam = {k.frame_index: k.world_from_cam for k in keyframes}
    refined = run_dir / "keyframes_refined.txt"
    if poses == "refined" and refined.is_file():
        frames, _, refined_poses = read_pose_table(refined)
        world_from_cam.update({int(k): pose for k, pose in zip(frames, refined_poses)})
    with_depth = all(k.prior is not None for k in keyframes)
    (out / "images").mkdir(parents=True, exist_ok=True)
    if with_depth:
        (out / "depth").mkdir(exist_ok=True)
    fx, fy, cx, cy = np.asarray(keyframes[0].intrinsics, np.float64)[:4]
    h, w = keyframes[0].image.shape[:2]
    frames_out, points, colours = [], [], []
    for keyframe in keyframes:
        name = f"frame_{keyframe.frame_index:06d}.png"
        cv2.imwrite(str(out / "images" / name), cv2.cvtColor(keyframe.image, cv2.COLOR_RGB2BGR))
        frame = {"file_path": f"images/{name}",
                 "transform_matrix": opencv_to_nerfstudio(world_from_cam[keyframe.frame_index]).tolist(),
                 "timestamp": keyframe.timestamp}
        if with_depth:
            depth = np.nan_to_num(keyframe.prior.depth, nan=0.0, posinf=0.0, neginf=0.0)
            cv2.imwrite(str(out / "depth" / name), np.clip(depth * DEPTH_SCALE + 0.5, 0, 65535).astype(np.uint16))
            frame["depth_file_path"] = f"depth/{name}"
        frames_out.append(frame)
        xyz, rgb = patch_points(keyframe)
        points.append(xyz)
        colours.append(rgb)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(points)))
    cloud.colors = o3d.utility.Vector3dVector(np.concatenate(colours).astype(np.float64) / 255.0)
    o3d.io.write_point_cloud(str(out / "sparse_pc.ply"), cloud)
    transforms = {
        "camera_model": "PINHOLE", "w": int(w), "h": int(h), "fl_x": float(fx), "fl_y": float(fy),
        # nerfstudio's pixel centres are at half-integers, OpenCV's at integers.
        "cx": float(cx) + 0.5, "cy": float(cy) + 0.5,
        "applied_transform": np.eye(4)[:3].tolist(), "ply_file_path": "sparse_pc.ply", "frames": frames_out,
    }
    path = out / "transforms.json"
    path.write_text(json.dumps(transforms, indent=2) + "\n")
    return path


def entrypoint() -> None:
    args = tyro.cli(ExportDatasetArgs)
    if not args.load_config.is_file():
        raise SystemExit(f"nerfvo-export-dataset: {args.load_config}: no such config.yml")
    path = export_dataset(args.load_config.parent, args.output_dir, args.poses)
    count = len(json.loads(path.read_text())["frames"])
    print(f"wrote {count} frames to {path}; next: ns-train nerfacto --data {args.output_dir}")


if __name__ == "__main__":
    entrypoint()
