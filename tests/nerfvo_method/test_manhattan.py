"""The Manhattan frame: the floor level and the walls facing the axes, from noisy normals of a turned box room."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfvo_method.dataset_export import DatasetFrame, write_dataset
from nerfvo_method.manhattan import cameras_up, cloud_normals, manhattan_frame


def _turn(yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """(3, 3) world_from_room: the room's heading `yaw_deg` about z, then tilted `tilt_deg` about x."""
    y, t = np.radians(yaw_deg), np.radians(tilt_deg)
    yaw = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    tilt = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    return tilt @ yaw


def _room_normals(world_from_room: np.ndarray, count: int, noise: float, clutter: float, seed: int = 0,
                  floor: float = 0.3):
    """Normals of a box room's floor (a share `floor`), ceiling and walls (either sign, `noise` radians), a share
    `clutter` of them random, in the world."""
    rng = np.random.default_rng(seed)
    axes = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], np.float64)
    share = np.array([floor, 0.1 * floor / 0.3, 0.2, 0.15, 0.15, 0.1])
    normals = axes[rng.choice(6, count, p=share / share.sum())] + rng.normal(0, noise, (count, 3))
    random = rng.random(count) < clutter
    normals[random] = rng.normal(size=(random.sum(), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return (normals * rng.choice([-1, 1], (count, 1))) @ world_from_room.T


def _axis_errors_deg(aligned_from_world: np.ndarray, world_from_room: np.ndarray) -> tuple[float, float]:
    """(the up's error, the largest error of the wall axes up to their 90 degree symmetry), degrees."""
    room_in_aligned = aligned_from_world @ world_from_room  # columns: the room's axes in the aligned frame
    up = np.degrees(np.arccos(np.clip(room_in_aligned[2, 2], -1, 1)))
    walls = max(np.degrees(np.arccos(np.clip(np.abs(room_in_aligned[:, i]).max(), -1, 1))) for i in (0, 1))
    return up, walls


@pytest.mark.parametrize("yaw, tilt, floor", [(0.0, 0.0, 0.3), (27.0, 12.0, 0.3), (-40.0, -15.0, 0.3), (61.0, 5.0, 0.3),
                                              (35.0, 8.0, 0.0)])
def test_a_turned_tilted_room_is_levelled_and_faced_to_the_axes(yaw, tilt, floor):
    """With or without a floor in view: walls facing two ways level the frame as well (floor 0.0)."""
    world_from_room = _turn(yaw, tilt)
    normals = _room_normals(world_from_room, 20000, noise=0.08, clutter=0.3, floor=floor)
    # The cameras' up: pitched 10 degrees from the room's up, as a hand-held camera looking down.
    up = world_from_room @ _turn(0.0, 10.0) @ np.array([0.0, 0.0, 1.0])
    frame = manhattan_frame(normals, up)
    assert np.allclose(frame.rotation @ frame.rotation.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(frame.rotation) == pytest.approx(1.0)
    up_error, wall_error = _axis_errors_deg(frame.rotation, world_from_room)
    assert up_error < 1.0 and wall_error < 1.0, (up_error, wall_error)
    assert (frame.floor_share > 0.2 or not floor) and frame.concentration > 0.5
    assert frame.cameras_tilt_deg == pytest.approx(10.0, abs=1.0)
    # Of the four headings the one nearest the world's: a turn of at most 45 degrees about the up.
    assert abs(frame.rotation[0] @ np.array([1.0, 0, 0])) >= np.cos(np.radians(45.5)) * np.cos(np.radians(tilt + 1))


def test_without_a_floor_the_up_is_the_cameras_and_without_walls_the_heading_is_kept():
    rng = np.random.default_rng(1)
    up = np.array([0.1, 0.0, 1.0]) / np.linalg.norm([0.1, 0.0, 1.0])
    blob = rng.normal(size=(5000, 3))
    blob = blob[np.abs(blob / np.linalg.norm(blob, axis=1, keepdims=True) @ up) < 0.5]  # nothing faces up
    frame = manhattan_frame(blob, up)  # (no two directions the walls share: their azimuths are random)
    assert frame.floor_share == 0.0 and frame.wall_share == 0.0 and np.allclose(frame.rotation[2], up)
    assert frame.concentration < 0.1 and "the cameras' mean up" in frame.describe()
    frame = manhattan_frame(np.tile(up, (100, 1)), up)  # a floor and no wall at all
    assert frame.wall_share == 0.0 and frame.rotation[0] @ np.array([0.0, 1.0, 0.0]) == pytest.approx(0.0, abs=1e-9)
    assert "no walls found" in frame.describe() and "the floor" in frame.describe()


def test_the_cameras_up_is_opencv_minus_y():
    world_from_cam = np.tile(np.eye(4), (3, 1, 1))
    assert np.allclose(cameras_up(world_from_cam), [0.0, -1.0, 0.0])


def test_a_point_cloud_s_planes_give_the_frame():
    """The patches' cloud path (no dense priors): points on a turned box's floor and two walls."""
    rng = np.random.default_rng(2)
    room = np.concatenate([
        np.stack([rng.uniform(-2, 2, 800), rng.uniform(-2, 2, 800), np.zeros(800)], 1),
        np.stack([np.full(600, 2.0), rng.uniform(-2, 2, 600), rng.uniform(0, 2.5, 600)], 1),
        np.stack([rng.uniform(-2, 2, 600), np.full(600, -2.0), rng.uniform(0, 2.5, 600)], 1)])
    world_from_room = _turn(33.0, 8.0)
    normals = cloud_normals((room + rng.normal(0, 0.005, room.shape)) @ world_from_room.T)
    up_error, wall_error = _axis_errors_deg(manhattan_frame(normals, world_from_room[:, 2]).rotation, world_from_room)
    assert up_error < 2.0 and wall_error < 2.0, (up_error, wall_error)


def test_the_turn_is_applied_to_every_pose_and_written_as_the_applied_transform(tmp_path):
    """transform_matrix = applied_transform @ the frame's pose (in nerfstudio's camera axes), and nerfstudio is told
    to keep the orientation."""
    from nerfvo_method.conventions import opencv_to_nerfstudio

    world_from_room = _turn(20.0, 5.0)
    frame = manhattan_frame(_room_normals(world_from_room, 5000, 0.05, 0.1), world_from_room[:, 2])
    rng = np.random.default_rng(3)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(3, 3))
    frames = [DatasetFrame(i, 0.1 * i, poses[i], rng.integers(0, 255, (16, 24, 3), dtype=np.uint8)) for i in range(3)]
    transforms = json.loads(write_dataset(tmp_path, [20.0, 20.0, 12.0, 8.0], frames, [], frame).read_text())
    applied = np.vstack([np.array(transforms["applied_transform"]), [0, 0, 0, 1]])
    assert np.allclose(applied[:3, :3], frame.rotation) and transforms["orientation_override"] == "none"
    for pose, entry in zip(poses, transforms["frames"]):
        assert np.allclose(np.array(entry["transform_matrix"]), opencv_to_nerfstudio(applied @ pose), atol=1e-12)
