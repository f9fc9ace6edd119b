from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh

from dataparsers.stream import Intrinsics
from dataparsers.synthetic.render import cast_depth, default_camera, handheld_path, make_intersector, render_frame
from dataparsers.synthetic.scene import build_room
from dataparsers.synthetic.writer import DEPTH_SCALE, generate_sequence


def test_layout_and_depth_agree_with_a_recast_of_the_mesh(tiny_sequence):
    root = tiny_sequence
    cam = json.loads((root / "cam.json").read_text())
    assert set(cam) == {"width", "height", "fx", "fy", "cx", "cy", "depth_scale"}
    assert cam["depth_scale"] == DEPTH_SCALE
    poses = np.loadtxt(root / "traj.txt").reshape(-1, 4, 4)
    assert len(poses) == 12
    assert len(list((root / "results").glob("frame*.jpg"))) == 12
    # Rotations orthonormal and right-handed, camera-to-world.
    for pose in poses:
        assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-6)
        assert np.isclose(np.linalg.det(pose[:3, :3]), 1.0, atol=1e-6)
    # Re-cast the saved mesh from the saved poses and compare with the saved depth PNGs.
    mesh = trimesh.load(root / "mesh.ply", force="mesh")
    camera = Intrinsics(cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"])
    intersector = make_intersector(mesh)
    for i in (0, 5, 11):
        saved = cv2.imread(str(root / "results" / f"depth{i:06d}.png"), cv2.IMREAD_ANYDEPTH) / cam["depth_scale"]
        recast, *_ = cast_depth(intersector, poses[i], camera)
        assert saved.shape == recast.shape
        assert (saved > 0).mean() > 0.99  # a closed room: every ray hits something
        err = np.abs(saved - recast)
        assert np.median(err) < 1e-3
        assert (err < 0.01).mean() > 0.99


def test_depth_is_z_depth_of_a_known_wall():
    # A camera at the origin of a big box looking along +x sees the wall at x = 5 at z-depth 5 everywhere.
    box = trimesh.creation.box(extents=[10.0, 10.0, 10.0])
    box.invert()
    world_from_cam = np.eye(4)
    world_from_cam[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # OpenCV: z forward = world +x
    depth, *_ = cast_depth(make_intersector(box), world_from_cam, default_camera(32, 24))
    assert np.allclose(depth, 5.0, atol=1e-6)


def test_deterministic_per_seed_and_textured(tmp_path):
    a = generate_sequence(tmp_path / "a", num_frames=2, width=48, height=32, seed=7)
    b = generate_sequence(tmp_path / "b", num_frames=2, width=48, height=32, seed=7)
    c = generate_sequence(tmp_path / "c", num_frames=2, width=48, height=32, seed=8)
    read = lambda root: cv2.imread(str(root / "results" / "frame000001.jpg"))  # noqa: E731
    assert np.array_equal(read(a), read(b))
    assert np.array_equal(np.loadtxt(a / "traj.txt"), np.loadtxt(b / "traj.txt"))
    assert not np.array_equal(np.loadtxt(a / "traj.txt"), np.loadtxt(c / "traj.txt"))
    # Fine texture: plenty of strong gradients (a patch tracker needs structure).
    grey = cv2.cvtColor(read(a), cv2.COLOR_BGR2GRAY).astype(np.float32)
    grad = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    assert (grad > 40).mean() > 0.05


def test_path_moves_like_a_hand_held_camera():
    poses = handheld_path(300, seed=0)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert 0.002 < np.median(steps) < 0.02  # millimetres per frame, as 7-Scenes
    assert steps.max() < 0.05  # smooth: no jumps
    z = poses[:, :3, 3][:, 2]
    assert (z > 1.0).all() and (z < 1.8).all()  # stays at head height inside the room


def test_supersampling_is_the_box_filter_of_a_finer_render():
    """n x n rays a pixel through the sub-pixel grid are the rays of the camera at n times the resolution, so the
    supersampled image is that finer image averaged over n x n blocks (to the uint8 rounding), and its depth the
    one-ray depth."""
    scene = build_room(0)
    intersector = make_intersector(scene.mesh)
    world_from_cam = handheld_path(1, 0)[0]
    coarse, fine = default_camera(32, 24), default_camera(128, 96)
    rgb4, depth4 = render_frame(scene, intersector, world_from_cam, coarse, supersample=4)
    rgb1, depth1 = render_frame(scene, intersector, world_from_cam, coarse)
    big, _ = render_frame(scene, intersector, world_from_cam, fine)
    blocks = big.astype(np.float64).reshape(24, 4, 32, 4, 3).mean(axis=(1, 3))
    assert np.abs(rgb4.astype(np.float64) - blocks).max() <= 1.0
    assert np.array_equal(depth4, depth1)
    # At 32x24 the room's texture is far finer than a pixel: one ray a pixel aliases it, so it differs from the box
    # filter by much more than the rounding.
    assert np.abs(rgb1.astype(np.float64) - blocks).mean() > 3.0  # 4.8 grey levels on average here
    with pytest.raises(ValueError, match="supersample"):
        render_frame(scene, intersector, world_from_cam, coarse, supersample=0)


def _angle_steps(poses: np.ndarray) -> np.ndarray:
    rel = np.einsum("nji,njk->nik", poses[:-1, :3, :3], poses[1:, :3, :3])
    return np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def test_speed_samples_the_same_path_faster_and_rotation_stays_on_the_spot():
    slow, fast = handheld_path(600, seed=5), handheld_path(200, seed=5, speed=3.0)
    assert np.allclose(fast, slow[::3])  # every third pose of the slow path
    turn = handheld_path(200, seed=5, speed=3.0, rotation_only=True)
    assert np.linalg.norm(np.diff(turn[:, :3, 3], axis=0), axis=1).max() < 0.002  # under 2 mm a frame
    assert np.allclose(turn[:, :3, :3], fast[:, :3, :3])  # the same gaze as the moving camera's
    assert np.median(_angle_steps(turn)) > 1.0  # degrees a frame


def test_texture_families_and_the_sensor(tmp_path):
    from dataparsers.synthetic.variation import Variation, apply_texture, sensor

    scene = build_room(2)
    smooth = apply_texture(scene, Variation(texture="smooth"), 2)
    assert smooth.textures.std(axis=(1, 2)).mean() < 0.4 * scene.textures.std(axis=(1, 2)).mean()
    photo = np.zeros((60, 80, 3), np.uint8)
    photo[:30] = (200, 40, 10)
    (tmp_path / "p").mkdir()
    cv2.imwrite(str(tmp_path / "p" / "a.png"), photo)
    tiled = apply_texture(scene, Variation(texture="photos", photos=tmp_path / "p"), 2).textures
    assert tiled.shape == scene.textures.shape
    red = np.abs(tiled[0] - np.array([10, 40, 200]) / 255).max(-1) < 0.02  # (BGR on disk, RGB in the texture)
    assert 0.4 < red.mean() < 0.6  # the photo's red half, tile after tile
    rgb = np.full((24, 32, 3), 128, np.uint8)
    assert sensor(rgb, 3, 10, Variation(), 0) is rgb
    drift = [sensor(rgb, i, 40, Variation(exposure=0.3), 0).mean() for i in range(40)]
    assert max(drift) - min(drift) > 40  # gain and offset drift over the sequence
    noisy = sensor(rgb, 3, 10, Variation(noise=4.0), 0).astype(float)
    assert 3.0 < noisy.std() < 5.0
    with pytest.raises(ValueError, match="--photos"):
        Variation(texture="photos").check()


def test_motion_blur_averages_renders_along_the_motion(tmp_path):
    from dataparsers.synthetic.variation import Variation

    sharp = generate_sequence(tmp_path / "sharp", num_frames=3, width=48, height=36, seed=4,
                              variation=Variation(speed=4.0))
    blurred = generate_sequence(tmp_path / "blur", num_frames=3, width=48, height=36, seed=4,
                                variation=Variation(speed=4.0, blur=3))
    read = lambda root: cv2.imread(str(root / "results" / "frame000002.jpg"), cv2.IMREAD_GRAYSCALE)  # noqa: E731
    energy = lambda g: np.abs(cv2.Laplacian(g.astype(np.float32), cv2.CV_32F)).mean()  # noqa: E731
    assert energy(read(blurred)) < 0.9 * energy(read(sharp))
    assert np.loadtxt(sharp / "traj.txt").tolist() == np.loadtxt(blurred / "traj.txt").tolist()  # same poses


def test_a_street_path_drives_forward_turns_left_and_stays_on_the_road():
    from dataparsers.synthetic.street import StreetLayout, build_street, street_path

    for speed in (1.0, 4.0):
        poses = street_path(150, seed=7, speed=speed)
        steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        assert np.allclose(np.median(steps), 0.3 * speed, rtol=0.05)  # metres a frame
        forward = poses[:, :3, 2]  # the optical axis in the world
        assert forward[0, 0] > 0.99 and forward[-1, 1] > 0.99  # from +x to +y: a left turn of 90 degrees
        assert np.all(np.abs(poses[:, 2, 3] - 1.6) < 0.05)  # a car's camera height
        street = build_street(7, StreetLayout.for_path(150, speed))
        _, clearance, _ = trimesh.proximity.closest_point(street.mesh, poses[:, :3, 3])
        assert clearance.min() > 1.5  # never inside a car, a pole or a building


def test_a_street_sequence_has_a_wide_view_a_sky_and_no_depth_beyond_ten_metres(tmp_path):
    from dataparsers.synthetic.variation import Variation

    root = generate_sequence(tmp_path / "street", num_frames=2, width=64, height=48, seed=3,
                             variation=Variation(motion="forward"))
    cam = json.loads((root / "cam.json").read_text())
    assert abs(2 * np.degrees(np.arctan(cam["width"] / 2 / cam["fx"])) - 85.0) < 1e-6
    depth = cv2.imread(str(root / "results" / "depth000001.png"), cv2.IMREAD_UNCHANGED).astype(float) / DEPTH_SCALE
    rgb = cv2.imread(str(root / "results" / "frame000001.jpg"))[..., ::-1].astype(float)
    sky = depth[:4] == 0
    assert sky.mean() > 0.3  # the sky, or façades beyond 10 m, over the top rows
    assert np.abs(rgb[:4][sky] - np.array([0.65, 0.78, 0.92]) * 255).max(-1).min() < 8  # some of it the sky's colour
    assert (depth[-4:] > 0).all() and depth.max() <= 10.0  # the road below, near
