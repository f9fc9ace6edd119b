"""Meshes for evaluation: TSDF fusion of depth maps, culling to what the cameras saw, ICP, and accuracy /
completion / precision / recall / F1 against a reference (Open3D and trimesh)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import trimesh
from jaxtyping import Bool, Float


@dataclass(frozen=True)
class View:
    """One evaluation camera: OpenCV pinhole K, cam_from_world, its size, and its ground-truth z-depth (metres, 0 =
    invalid) for the occlusion test when there is one."""

    K: Float[np.ndarray, "3 3"]
    cam_from_world: Float[np.ndarray, "4 4"]
    width: int
    height: int
    depth: Optional[Float[np.ndarray, "H W"]] = None


def seen_by(points: Float[np.ndarray, "P 3"], views: Sequence[View], depth_margin: float = 0.05,
            near: float = 0.05) -> Bool[np.ndarray, "P"]:
    """Points inside some view's frustum (in front of it, projecting into the image) and, where the view has depth,
    not behind the surface it saw by more than `depth_margin`."""
    points = np.asarray(points, np.float64)
    seen = np.zeros(len(points), bool)
    todo = np.arange(len(points))  # the points no view has seen yet: each view tests only those
    for view in views:
        if len(todo) == 0:
            break
        R, t = view.cam_from_world[:3, :3], view.cam_from_world[:3, 3]
        cam = points[todo] @ R.T + t  # (P', 3)
        front = cam[:, 2] > near
        index, cam = todo[front], cam[front]
        z = cam[:, 2]
        (fx, _, cx), (_, fy, cy) = view.K[0], view.K[1]
        u = np.round(fx * cam[:, 0] / z + cx).astype(np.int64)
        v = np.round(fy * cam[:, 1] / z + cy).astype(np.int64)
        inside = (u >= 0) & (u < view.width) & (v >= 0) & (v < view.height)
        index, z, u, v = index[inside], z[inside], u[inside], v[inside]
        if view.depth is not None:
            d = view.depth[v, u]
            visible = (d > 0) & (z <= d + depth_margin)
            index = index[visible]
        seen[index] = True
        todo = todo[~seen[todo]]
    return seen


def cull(mesh: trimesh.Trimesh, views: Sequence[View], depth_margin: float = 0.05,
         max_edge: Optional[float] = None) -> trimesh.Trimesh:
    """The faces whose centre some view saw (frustum and depth test); with `max_edge`, faces are first split until no
    edge is longer (a room modelled with a few large triangles would otherwise be kept or dropped whole)."""
    if len(mesh.faces) == 0:
        return mesh.copy()
    if max_edge is not None:
        vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge, max_iter=16)
        mesh = trimesh.Trimesh(vertices, faces, process=False)
    keep = seen_by(mesh.triangles_center, views, depth_margin)
    culled = mesh.copy()
    culled.update_faces(keep)
    culled.remove_unreferenced_vertices()
    return culled


def tsdf_fusion(colors: Sequence[np.ndarray], depths: Sequence[np.ndarray], views: Sequence[View],
                voxel_size: float, max_depth: float, max_resolution: int = 320) -> trimesh.Trimesh:
    """Open3D's TSDF of (H, W, 3) uint8 colours and (H, W) float z-depths (metres) seen from the views, in a cube
    around the back-projected depth (Open3D 0.20's scalable volume extracts nothing here, so a uniform one, at
    `voxel_size` or coarser so that it has at most `max_resolution` voxels a side)."""
    import open3d as o3d

    lo, hi = _depth_bounds(depths, views, max_depth)
    if lo is None:
        return trimesh.Trimesh()
    length = float(np.max(hi - lo)) + 8 * voxel_size
    resolution = int(min(max_resolution, max(8, np.ceil(length / voxel_size))))
    voxel = length / resolution
    volume = o3d.pipelines.integration.UniformTSDFVolume(
        length=length, resolution=resolution, sdf_trunc=4 * voxel,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=(lo - 4 * voxel_size).reshape(3, 1),
    )
    for color, depth, view in zip(colors, depths, views):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(color, np.uint8)),
            o3d.geometry.Image(np.ascontiguousarray(depth, np.float32)),
            depth_scale=1.0, depth_trunc=max_depth, convert_rgb_to_intensity=False,
        )
        K = view.K
        intrinsic = o3d.camera.PinholeCameraIntrinsic(view.width, view.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        volume.integrate(rgbd, intrinsic, view.cam_from_world)
    mesh = volume.extract_triangle_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles),
                           vertex_colors=(np.asarray(mesh.vertex_colors) * 255).astype(np.uint8), process=False)


def _depth_bounds(depths, views, max_depth, stride: int = 4):
    """Bounding box of the depth maps' points in the world (every `stride`-th pixel), or (None, None)."""
    from nerfvo_method.dense.normals import backproject

    points = []
    for depth, view in zip(depths, views):
        d = np.asarray(depth, np.float64)
        cam = backproject(d, view.K[[0, 1, 0, 1], [0, 1, 2, 2]])[::stride, ::stride]
        keep = (cam[..., 2] > 0) & (cam[..., 2] < max_depth)
        if not keep.any():
            continue
        world_from_cam = np.linalg.inv(view.cam_from_world)
        points.append(cam[keep] @ world_from_cam[:3, :3].T + world_from_cam[:3, 3])
    if not points:
        return None, None
    points = np.concatenate(points)
    return np.percentile(points, 0.5, axis=0), np.percentile(points, 99.5, axis=0)


def icp(source: trimesh.Trimesh, target: trimesh.Trimesh, threshold: float, samples: int = 50_000,
        seed: int = 0) -> Float[np.ndarray, "4 4"]:
    """Point-to-point ICP (Open3D) of points sampled on source onto target, from the identity (the caller has
    already applied the trajectory's Sim(3))."""
    import open3d as o3d

    if len(source.faces) == 0 or len(target.faces) == 0:
        return np.eye(4)
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_sample(source, samples, seed)))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_sample(target, samples, seed + 1)))
    result = o3d.pipelines.registration.registration_icp(
        a, b, threshold, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPoint()
    )
    return np.asarray(result.transformation)


@dataclass(frozen=True)
class MeshScores:
    """Distances in the meshes' units (reported in cm by the caller); ratios in [0, 1]."""

    accuracy: float
    """mean distance from the estimate's surface samples to the reference surface"""
    completion: float
    """mean distance from the reference's surface samples to the estimate's surface"""
    precision: float
    recall: float
    f1: float
    threshold: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def score(estimate: trimesh.Trimesh, reference: trimesh.Trimesh, threshold: float = 0.05,
          samples: int = 200_000, seed: int = 0) -> MeshScores:
    """Accuracy, completion, precision, recall and F1 at `threshold`, from points sampled uniformly on each surface
    and their exact distances to the other surface (Open3D ray-casting scene)."""
    if len(estimate.faces) == 0 or len(reference.faces) == 0:
        return MeshScores(float("inf"), float("inf"), 0.0, 0.0, 0.0, threshold)
    to_reference = _distance_to(reference, _sample(estimate, samples, seed))
    to_estimate = _distance_to(estimate, _sample(reference, samples, seed + 1))
    precision = float(np.mean(to_reference < threshold))
    recall = float(np.mean(to_estimate < threshold))
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return MeshScores(float(to_reference.mean()), float(to_estimate.mean()), precision, recall, f1, threshold)


def _sample(mesh: trimesh.Trimesh, count: int, seed: int) -> np.ndarray:
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, np.float64)


def _distance_to(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(np.float64)
