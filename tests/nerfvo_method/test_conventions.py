from __future__ import annotations

import numpy as np
import pytest

from nerfvo_method.conventions import nerfstudio_to_opencv, opencv_to_nerfstudio
from nerfvo_method.scene_transform import SceneTransform


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        poses[i, :3, :3] = q * np.sign(np.linalg.det(q))
        poses[i, :3, 3] = rng.normal(size=3) * 2
    return poses


def test_opencv_to_nerfstudio_flips_camera_axes_only():
    pose = _random_poses(1)[0]
    gl = opencv_to_nerfstudio(pose)
    # Same centre; the camera looks along -z in nerfstudio, +z in OpenCV; y flips.
    assert np.allclose(gl[:3, 3], pose[:3, 3])
    assert np.allclose(gl[:3, 2], -pose[:3, 2]) and np.allclose(gl[:3, 1], -pose[:3, 1])
    assert np.allclose(gl[:3, 0], pose[:3, 0])
    assert np.allclose(nerfstudio_to_opencv(gl), pose)


def test_scene_transform_round_trip_and_fits_the_cameras_in_the_unit_box():
    poses = _random_poses(20)
    t = SceneTransform.from_cameras(poses)
    nerf = t.poses_to_nerf(poses)
    assert np.abs(nerf[:, :3, 3]).max() <= 1.0 + 1e-9
    assert np.allclose(t.poses_from_nerf(nerf), poses)
    # The similarity maps camera centres exactly as it maps points.
    centres = nerf[:, :3, 3]
    assert np.allclose(t.points_from_nerf(centres), poses[:, :3, 3])
    assert np.allclose((t.matrix() @ np.c_[poses[:, :3, 3], np.ones(20)].T).T[:, :3], centres)


def test_a_given_world_rotation_replaces_the_cameras_up_and_the_cameras_still_fit():
    """The scene's planes' rotation (manhattan.py) in place of the mean camera up's: turned, centred, scaled."""
    poses = _random_poses(20)
    a = np.radians(35.0)
    rotation = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    t = SceneTransform.from_cameras(poses, rotation=rotation)
    assert np.array_equal(t.rotation, rotation)
    assert not np.allclose(SceneTransform.from_cameras(poses).rotation, rotation)
    nerf = t.poses_to_nerf(poses)
    assert np.abs(nerf[:, :3, 3]).max() == pytest.approx(1.0) and np.allclose(nerf[:, :3, 3].mean(0), 0.0)
    assert np.allclose(nerf[:, :3, :3], rotation @ poses[:, :3, :3])


def test_frames_ride_on_the_refined_keyframes_either_side():
    from scipy.spatial.transform import Rotation

    from nerfvo_method.frontend.trajectory import place_frames

    rng = np.random.default_rng(0)
    tracked = np.tile(np.eye(4), (10, 1, 1))
    tracked[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.2, (10, 3))).as_matrix()
    tracked[:, :3, 3] = rng.normal(0, 1, (10, 3))
    keyframes = np.array([1, 6])
    shift = np.eye(4)
    shift[:3, 3] = [0.5, 0, 0]
    refined = np.stack([tracked[1], shift @ tracked[6]])  # keyframe 6 moved by the joint optimisation
    placed = place_frames(tracked, keyframes, refined)
    np.testing.assert_allclose(placed[[0, 1]], tracked[[0, 1]], atol=1e-9)  # on keyframe 1, and before it
    np.testing.assert_allclose(placed[[6, 7, 9]], (shift @ tracked)[[6, 7, 9]], atol=1e-9)  # on 6, and after it
    for i in (2, 3, 4, 5):  # between them: the correction (0.5 m along x) in proportion, the rotation as tracked
        part = np.eye(4)
        part[:3, 3] = [0.5 * (i - 1) / 5, 0, 0]
        np.testing.assert_allclose(placed[i], part @ tracked[i], atol=1e-9)
