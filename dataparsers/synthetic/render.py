"""Ray casting the procedural room (trimesh + embree) and the hand-held camera path."""

from __future__ import annotations

import numpy as np
import trimesh

from dataparsers.stream import Intrinsics, focal_from_fov
from dataparsers.synthetic.scene import RoomScene, sample_texture


def default_camera(width: int, height: int, fov_deg: float | None = None) -> Intrinsics:
    """A camera of `fov_deg` horizontal field of view (None: about 58 degrees, f = 0.9 width), square pixels,
    principal point at the image centre."""
    f = 0.9 * width if fov_deg is None else focal_from_fov(width, fov_deg)
    return Intrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def ray_directions_cam(camera: Intrinsics, offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """(H*W, 3) unnormalised ray directions with z = 1, OpenCV axes, row-major pixel order, through each pixel's
    centre moved by `offset` (du, dv) pixels."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    x = (u + offset[0] - camera.cx) / camera.fx
    y = (v + offset[1] - camera.cy) / camera.fy
    return np.stack([x, y, np.ones_like(x)], -1).reshape(-1, 3)


def make_intersector(mesh: trimesh.Trimesh):
    """Embree's intersector where embreex is installed, trimesh's own otherwise (slower, same answers)."""
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh)
    except Exception:  # embreex missing or failing to load
        from trimesh.ray.ray_triangle import RayMeshIntersector

        return RayMeshIntersector(mesh)


def cast_depth(intersector, world_from_cam: np.ndarray, camera: Intrinsics, offset: tuple[float, float] = (0.0, 0.0)):
    """Casts one ray per pixel (through its centre, moved by `offset` pixels).

    Returns z-depth (H, W) in metres (0 where nothing is hit), the hit points (N, 3), the hit triangle indices (N,)
    and the flat pixel indices (N,) of the hits.
    """
    dirs_cam = ray_directions_cam(camera, offset)
    rot, centre = world_from_cam[:3, :3], world_from_cam[:3, 3]
    dirs_world = dirs_cam @ rot.T
    norms = np.linalg.norm(dirs_world, axis=1, keepdims=True)
    origins = np.broadcast_to(centre, dirs_world.shape)
    locations, index_ray, index_tri = intersector.intersects_location(
        origins, dirs_world / norms, multiple_hits=False
    )
    depth = np.zeros(camera.height * camera.width, np.float64)
    # z-depth is the hit's coordinate along the camera's optical axis.
    depth[index_ray] = (locations - centre) @ rot[:, 2]
    return depth.reshape(camera.height, camera.width), locations, index_tri, index_ray


def render_frame(scene: RoomScene, intersector, world_from_cam: np.ndarray, camera: Intrinsics, supersample: int = 1):
    """Renders colour (H, W, 3) uint8 RGB and z-depth (H, W) float metres at the pixel centres.

    `supersample` n > 1 averages each pixel's colour over n x n rays on a regular grid across the pixel (a box
    filter, as a sensor integrates over its pixel's area) rather than taking the one ray through its centre, so that
    texture and edges finer than a pixel blend rather than alias (the one-ray image's fine texture crawls from
    view to view)."""
    if supersample < 1:
        raise ValueError(f"supersample must be at least 1, got {supersample}")
    depth, points, tri, ray = cast_depth(intersector, world_from_cam, camera)
    if supersample == 1:
        colour = _shade(scene, world_from_cam, camera, points, tri, ray)
    else:
        grid = (np.arange(supersample) + 0.5) / supersample - 0.5  # sub-pixel offsets, (n,)
        colour = np.zeros((camera.height * camera.width, 3), np.float64)
        centre = (points, tri, ray)  # an odd n's middle sub-ray is the centre ray, already cast for the depth
        for dv in grid:
            for du in grid:
                hits = centre if du == 0 and dv == 0 else cast_depth(intersector, world_from_cam, camera,
                                                                      (float(du), float(dv)))[1:]
                colour += _shade(scene, world_from_cam, camera, *hits)
        colour /= supersample**2
    rgb = (np.clip(colour, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(camera.height, camera.width, 3)
    return rgb, depth


def _shade(scene: RoomScene, world_from_cam: np.ndarray, camera: Intrinsics, points: np.ndarray, tri: np.ndarray,
           ray: np.ndarray) -> np.ndarray:
    """(H*W, 3) float32 colour of one ray per pixel from `cast_depth`'s hits (the background where none hits)."""
    normals = scene.mesh.face_normals[tri]
    view = points - world_from_cam[:3, 3]
    flip = np.einsum("ij,ij->i", normals, view) > 0
    normals = np.where(flip[:, None], -normals, normals)
    albedo = sample_texture(scene, points, normals, scene.face_material[tri])
    to_light = scene.light_position - points
    dist = np.linalg.norm(to_light, axis=1, keepdims=True)
    lambert = np.clip(np.einsum("ij,ij->i", normals, to_light / dist), 0, 1)[:, None]
    shade = 0.35 + 0.75 * lambert / (1.0 + scene.light_falloff * dist**2)
    colour = np.tile(np.asarray(scene.background, np.float32), (camera.height * camera.width, 1))
    colour[ray] = albedo * shade
    return colour


def look_at_world_from_cam(position: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world (4, 4) in OpenCV axes (x right, y down, z forward) in a z-up world."""
    forward = target - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, down, forward], 1)
    pose[:3, 3] = position
    return pose


def handheld_path(num_frames: int, seed: int, speed: float = 1.0, rotation_only: bool = False,
                  offset: float = 0.0) -> np.ndarray:
    """(N, 4, 4) world_from_cam poses: a slow arc through the room's middle looking at the walls, plus the small,
    smooth shake of a hand-held camera (sums of sinusoids with random phases). About 7 mm and 0.5 degrees a frame,
    as in 7-Scenes, times `speed`; `rotation_only`: the gaze of that path from near the arc's start (under 2 mm a
    frame of shake); `offset`: the path's time is shifted by this many frames (a motion blur's sub-frames)."""
    rng = np.random.default_rng(seed + 1000)
    t = (np.arange(num_frames, dtype=np.float64) + offset) * speed
    omega = 0.007
    theta0 = rng.uniform(0, 2 * np.pi)
    centre = np.array([0.2, -0.1, 1.4])
    theta = theta0 + omega * t

    def shake(amplitude: float) -> np.ndarray:
        freqs = rng.uniform(0.03, 0.12, 3)
        phases = rng.uniform(0, 2 * np.pi, 3)
        return amplitude * sum(np.sin(f * t + p) for f, p in zip(freqs, phases)) / 3.0

    pos = np.stack(
        [
            centre[0] + 1.0 * np.cos(theta) + shake(0.03),
            centre[1] + 0.7 * np.sin(theta) + shake(0.03),
            centre[2] + 0.12 * np.sin(2.3 * theta) + shake(0.02),
        ],
        1,
    )
    heading = theta + 0.7 + 0.35 * np.sin(0.011 * t + rng.uniform(0, 6)) + shake(0.03)
    pitch = -0.18 + 0.12 * np.sin(0.008 * t + rng.uniform(0, 6)) + shake(0.02)
    look = np.stack([np.cos(heading) * np.cos(pitch), np.sin(heading) * np.cos(pitch), np.sin(pitch)], 1)
    roll = shake(0.03)
    if rotation_only:  # (drawn last: the gaze is the moving path's)
        start = centre + np.array([np.cos(theta0), 0.7 * np.sin(theta0), 0.0])
        pos = start + np.stack([shake(0.004), shake(0.004), shake(0.003)], 1) / max(speed, 1.0)
    return np.stack([look_at_world_from_cam(p, p + d, r) for p, d, r in zip(pos, look, roll)])
