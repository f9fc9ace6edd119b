"""The evaluation's metrics on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from nerfvo_method.eval import mesh_metrics
from tracker.trajectory_error import Sim3, ate
from nerfvo_method.eval.image_metrics import PSNR_CAP_DB, ImageMetrics


def _trajectory(n=40, seed=0):
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.3, (n, 3))).as_matrix()
    poses[:, :3, 3] = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    return poses


def test_ate_of_a_trajectory_against_itself_under_a_known_sim3_is_zero():
    gt = _trajectory()
    similarity = Sim3(Rotation.from_rotvec([0.3, -1.0, 0.5]).as_matrix(), np.array([2.0, -1.0, 0.5]), 3.7)
    estimate = similarity.poses(gt)
    result = ate(estimate, gt)
    assert result.rmse < 1e-9
    assert result.alignment.scale == pytest.approx(1 / 3.7)
    # ... and not zero for a perturbed one; SE(3) alignment cannot undo the scale
    noisy = estimate.copy()
    noisy[:, :3, 3] += np.random.default_rng(1).normal(0, 0.05, (len(gt), 3))
    assert ate(noisy, gt).rmse > 0.005
    assert ate(estimate, gt, with_scale=False).rmse > 0.1


def test_ate_skips_frames_without_ground_truth():
    gt = _trajectory()
    gt[5] = np.nan
    assert ate(gt.copy(), gt).frames == len(gt) - 1


def _plane(z=0.0, size=2.0, divisions=20):
    grid = trimesh.creation.box(extents=(size, size, 1e-3))
    plane = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(grid.vertices, grid.faces, size / divisions))
    plane.apply_translation([0, 0, z])
    return plane


def test_accuracy_and_completion_of_a_mesh_against_itself_are_zero_and_against_a_shifted_copy_the_shift():
    mesh = _plane()
    scores = mesh_metrics.score(mesh, mesh, threshold=0.05, samples=20_000)
    assert scores.accuracy < 1e-5 and scores.completion < 1e-5 and scores.f1 == pytest.approx(1.0)
    shifted = mesh.copy()
    shifted.apply_translation([0, 0, 0.2])
    # the box is 1 mm thick: the shifted copy's nearest surface is 0.2 - 0.001 away
    scores = mesh_metrics.score(shifted, mesh, threshold=0.05, samples=20_000)
    assert scores.accuracy == pytest.approx(0.199, abs=2e-3) and scores.completion == pytest.approx(0.199, abs=2e-3)
    assert scores.precision == 0.0 and scores.recall == 0.0 and scores.f1 == 0.0


def _camera_looking_down_z(width=64, height=48):
    K = np.array([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
    world_from_cam = np.eye(4)
    world_from_cam[:3, 3] = [0, 0, -2.0]  # at z = -2 looking along +z
    return K, np.linalg.inv(world_from_cam)


def test_culling_removes_a_face_no_camera_sees():
    K, cam_from_world = _camera_looking_down_z()
    seen = trimesh.Trimesh([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0, 0.1, 0]], [[0, 1, 2]])
    behind = trimesh.Trimesh([[-0.1, -0.1, -3], [0.1, -0.1, -3], [0, 0.1, -3]], [[0, 1, 2]])
    aside = trimesh.Trimesh([[9.9, 0, 0], [10.1, 0, 0], [10, 0.2, 0]], [[0, 1, 2]])
    occluded = trimesh.Trimesh([[-0.1, -0.1, 1], [0.1, -0.1, 1], [0, 0.1, 1]], [[0, 1, 2]])
    mesh = trimesh.util.concatenate([seen, behind, aside, occluded])
    depth = np.full((48, 64), 2.0)  # the camera saw a surface at z = 0 (depth 2): z = 1 is behind it
    view = mesh_metrics.View(K, cam_from_world, 64, 48, depth)
    culled = mesh_metrics.cull(mesh, [view])
    assert len(culled.faces) == 1
    np.testing.assert_allclose(culled.vertices[:, 2], 0.0)
    # without depth, only the frustum test applies: the occluded face stays
    assert len(mesh_metrics.cull(mesh, [mesh_metrics.View(K, cam_from_world, 64, 48)]).faces) == 2


def test_tsdf_of_a_rendered_plane_lands_on_the_plane():
    K, cam_from_world = _camera_looking_down_z()
    view = mesh_metrics.View(K, cam_from_world, 64, 48)
    depth = np.full((48, 64), 2.0, np.float32)
    colors = np.full((48, 64, 3), 128, np.uint8)
    mesh = mesh_metrics.tsdf_fusion([colors], [depth], [view], voxel_size=0.02, max_depth=4.0)
    assert len(mesh.faces) > 0
    assert np.abs(mesh.vertices[:, 2]).max() < 0.03


def test_psnr_of_an_image_against_itself_is_the_documented_cap():
    metrics = ImageMetrics()
    image = torch.rand(32, 40, 3)
    same = metrics(image, image)
    assert same["psnr"] == PSNR_CAP_DB and same["ssim"] == pytest.approx(1.0, abs=1e-4)
    noisy = metrics((image + 0.1 * torch.randn_like(image)).clamp(0, 1), image)
    assert 10 < noisy["psnr"] < 30
    if not metrics.lpips_available:
        assert np.isnan(same["lpips"])


def test_culling_splits_large_faces_before_testing_them():
    K, cam_from_world = _camera_looking_down_z()
    # one big triangle whose centre is outside the view but whose corner the camera sees
    big = trimesh.Trimesh([[-0.2, -0.2, 0], [20, -0.2, 0], [-0.2, 20, 0]], [[0, 1, 2]])
    view = mesh_metrics.View(K, cam_from_world, 64, 48)
    assert len(mesh_metrics.cull(big, [view]).faces) == 0
    culled = mesh_metrics.cull(big, [view], max_edge=0.1)
    assert len(culled.faces) > 0 and culled.vertices[:, :2].max() < 2.0


def _seen_by_reference(points, views, depth_margin=0.05, near=0.05):
    """The slow reference of `mesh_metrics.seen_by`: every point projected into every view."""
    seen = np.zeros(len(points), bool)
    for view in views:
        cam = np.c_[points, np.ones(len(points))] @ view.cam_from_world[:3].T
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (cam @ view.K.T)[:, :2] / z[:, None]
        uv[z <= near] = -1
        u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        inside = (z > near) & (u >= 0) & (u < view.width) & (v >= 0) & (v < view.height)
        if view.depth is not None:
            d = np.zeros(len(points))
            d[inside] = view.depth[v[inside], u[inside]]
            inside &= (d > 0) & (z <= d + depth_margin)
        seen |= inside
    return seen


def test_seen_by_matches_its_reference_on_random_points_and_views():
    rng = np.random.default_rng(3)
    points = rng.uniform(-3, 3, (20_000, 3))
    views = []
    for i in range(6):
        world_from_cam = np.eye(4)
        world_from_cam[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.8, 3)).as_matrix()
        world_from_cam[:3, 3] = rng.normal(0, 1.0, 3)
        depth = rng.uniform(0.5, 4.0, (48, 64)) if i % 2 == 0 else None
        if depth is not None:
            depth[rng.random((48, 64)) < 0.2] = 0.0  # invalid pixels
        views.append(mesh_metrics.View(_camera_looking_down_z()[0], np.linalg.inv(world_from_cam), 64, 48, depth))
    fast = mesh_metrics.seen_by(points, views)
    assert 0.02 < fast.mean() < 0.98
    np.testing.assert_array_equal(fast, _seen_by_reference(points, views))
