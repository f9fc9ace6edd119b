from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_data
from dataparsers.detect import detect_format, open_stream
from dataparsers.stream import DataError
from layouts import LAYOUTS, TUM_T0, load_source

EXPECTED_TIMESTAMPS = {
    "replica": lambda i: float(i),
    "tum": lambda i: TUM_T0 + i * 0.0333,
    "scannet": lambda i: float(i),
    "7scenes": lambda i: float(i + 100),
    "kitti": lambda i: float(i),
    "images": lambda i: float(i * 5),
}
HAS_POSES = {"replica", "tum", "scannet", "7scenes", "kitti"}
HAS_DEPTH = {"replica": 1 / 6553.5, "tum": 1 / 5000, "scannet": 1e-3, "7scenes": 1e-3}


@pytest.fixture(scope="module")
def layouts(tiny_sequence, tmp_path_factory):
    root = tmp_path_factory.mktemp("layouts")
    return {name: make(tiny_sequence, root / name) for name, make in LAYOUTS.items()}


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_reader_matches_the_source(name, layouts, tiny_sequence):
    cam, poses, images, depths = load_source(tiny_sequence)
    root = layouts[name]
    assert detect_format(root) == name
    stream = open_stream(root)
    assert len(stream) == len(images)
    assert np.allclose(stream.timestamps, [EXPECTED_TIMESTAMPS[name](i) for i in range(len(images))], atol=1e-6)
    intr = stream.intrinsics
    assert (intr.width, intr.height) == (cam["width"], cam["height"])
    expected = [cam["fx"], cam["fy"], cam["cx"], cam["cy"]]
    if name == "tum":  # TUM's intrinsics are the freiburg3 camera's (from the folder's name), scaled to 64x48
        s = 64 / 640
        expected = [535.4 * s, 539.2 * s, (320.1 + 0.5) * s - 0.5, (247.6 + 0.5) * s - 0.5]
    assert np.allclose([intr.fx, intr.fy, intr.cx, intr.cy], expected, atol=1e-4)
    for i in (0, len(images) - 1):
        image = stream.image(i)
        assert image.shape == (cam["height"], cam["width"], 3) and image.dtype == np.uint8
        reference = images[i][..., ::-1].astype(np.float32)  # RGB
        if name == "kitti":  # grey
            reference = reference.mean(-1, keepdims=True)
            image = image[..., :1]
        assert np.abs(image.astype(np.float32) - reference).mean() < 4.0
    if name in HAS_POSES:
        # camera-to-world, OpenCV axes: exactly the generator's poses.
        assert np.allclose(stream.gt_poses(), poses, atol=1e-5)
    else:
        assert not stream.has_gt_poses
    if name in HAS_DEPTH:
        depth = stream.gt_depth(3)
        assert np.allclose(depth, depths[3], atol=HAS_DEPTH[name] + 1e-6)


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_resize_scales_intrinsics_and_select_keeps_order(name, layouts):
    stream = open_stream(layouts[name], stride=2, start=1, resize=(32, 24))
    native = open_stream(layouts[name])
    assert np.allclose(stream.timestamps, native.timestamps[1::2])
    a, b = stream.intrinsics, native.intrinsics
    assert (a.width, a.height) == (32, 24)
    assert np.isclose(a.fx, b.fx * 32 / b.width) and np.isclose(a.fy, b.fy * 24 / b.height)
    assert np.isclose(a.cx, (b.cx + 0.5) * 32 / b.width - 0.5)
    assert stream.image(0).shape == (24, 32, 3)
    if name in HAS_DEPTH:
        assert stream.gt_depth(0).shape == (24, 32)


def test_tum_distortion_by_camera_and_undistortion(layouts, tmp_path):
    import shutil

    fr1 = tmp_path / "rgbd_dataset_freiburg1_tiny"
    shutil.copytree(layouts["tum"], fr1)
    stream = open_stream(fr1)
    assert stream.native_intrinsics.distortion is not None and stream.intrinsics.distortion is None
    assert np.isclose(stream.native_intrinsics.fx, 517.3 * 64 / 640)
    raw = open_stream(layouts["tum"]).image(0)
    assert not np.array_equal(stream.image(0), raw)  # fr1's distortion was removed


def test_scannet_invalid_pose_is_masked_and_logged(layouts, tmp_path, caplog):
    import shutil

    root = tmp_path / "scene"
    shutil.copytree(layouts["scannet"], root)
    (root / "pose" / "2.txt").write_text("-inf -inf -inf -inf\n" * 4)
    with caplog.at_level("WARNING"):
        stream = open_stream(root)
    assert len(stream) == 12 and stream.records[2].gt_world_from_cam is None
    assert stream.records[3].gt_world_from_cam is not None
    assert "invalid" in caplog.text


def test_video_with_calibration(layouts, tmp_path):
    import cv2

    cam_images = sorted(layouts["images"].glob("*.png"))
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for path in cam_images:
        writer.write(cv2.imread(str(path)))
    writer.release()
    (tmp_path / "clip.txt").write_text("50 50 31.5 23.5 0.1 -0.05 0 0\n")
    stream = open_stream(video)
    assert len(stream) == len(cam_images)
    assert stream.native_intrinsics.distortion == (0.1, -0.05, 0.0, 0.0)
    frames = [image for _, image in stream]
    assert len(frames) == len(cam_images) and frames[5].shape == (48, 64, 3)
    (tmp_path / "clip.txt").unlink()
    # Without one, the message says how to give it and proposes a 65 degree field of view at the video's size.
    with pytest.raises(DataError, match=r"clip.avi: no calibration file.*calib.txt.*--calibration FILE.*64x48.*"
                                        r"50\.2 50\.2 32\.0 24\.0 \(or give --fov 65\)"):
        open_stream(video)
    # With --fov, a pinhole camera of that horizontal field of view, said in a warning.
    guessed = open_stream(video, fov=90.0).native_intrinsics
    assert (guessed.fx, guessed.fy) == pytest.approx((32.0, 32.0))
    assert (guessed.cx, guessed.cy, guessed.distortion) == (32.0, 24.0, None)


def test_frames_without_a_calibration_take_the_fov_or_the_exif_focal_length(layouts, tmp_path, caplog):
    import shutil

    from PIL import Image

    root = tmp_path / "frames"
    shutil.copytree(layouts["images"], root)
    (root / "calib.txt").unlink()
    with pytest.raises(DataError, match="no calibration file"):
        open_stream(root)
    intrinsics = open_stream(root, fov=60.0).native_intrinsics
    assert intrinsics.fx == pytest.approx(32.0 / np.tan(np.radians(30.0))) and intrinsics.cx == 32.0
    assert "no calibration file; intrinsics from --fov 60 degrees" in caplog.text
    with pytest.raises(DataError, match="--fov must be .* between 1 and 179 degrees, got 0.5"):
        open_stream(root, fov=0.5)
    # A JPEG's EXIF focal length in 35 mm terms: f = f35 / 43.27 mm times the image's diagonal in pixels.
    jpegs = tmp_path / "jpegs"
    jpegs.mkdir()
    for i, path in enumerate(sorted(root.glob("*.png"))):
        exif = Image.Exif()
        exif.get_ifd(0x8769)[0xA405] = 26  # FocalLengthIn35mmFilm
        Image.open(path).convert("RGB").save(jpegs / f"frame_{i:04d}.jpg", exif=exif)
    intrinsics = open_stream(jpegs).native_intrinsics
    assert intrinsics.fx == pytest.approx(26.0 / np.hypot(36.0, 24.0) * np.hypot(64, 48))
    assert "EXIF focal length (26 mm in 35 mm terms)" in caplog.text
    # A calibration file wins over --fov.
    (jpegs / "calib.txt").write_text("50 50 31.5 23.5\n")
    assert open_stream(jpegs, fov=60.0).native_intrinsics.fx == 50.0
    assert "--fov 60 is not" in caplog.text


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda root: (root / "calib.txt").write_text("500 500 320\n"), "expected 4 or 8 or 9 numbers, found 3"),
        (lambda root: (root / "calib.txt").unlink(), "no calibration file"),
        (lambda root: (root / "img_0010.png").write_bytes(b"garbage"), "img_0010.png: unreadable or corrupt"),
    ],
)
def test_image_folder_bad_input_names_the_file(layouts, tmp_path, mutate, message):
    import shutil

    root = tmp_path / "frames"
    shutil.copytree(layouts["images"], root)
    mutate(root)
    with pytest.raises(DataError, match=message):
        stream = open_stream(root)
        for _ in stream:
            pass


def test_frames_of_different_sizes(layouts, tmp_path):
    import shutil

    import cv2

    root = tmp_path / "frames"
    shutil.copytree(layouts["images"], root)
    cv2.imwrite(str(root / "img_0015.png"), np.zeros((10, 10, 3), np.uint8))
    stream = open_stream(root)
    with pytest.raises(DataError, match="img_0015.png: image is 10x10.*different sizes"):
        for _ in stream:
            pass


def test_tum_bad_input(layouts, tmp_path):
    import shutil

    root = tmp_path / "rgbd_dataset_freiburg3_x"
    shutil.copytree(layouts["tum"], root)
    lines = (root / "rgb.txt").read_text().splitlines()
    (root / "rgb.txt").write_text("\n".join([lines[0], lines[3], lines[2], *lines[4:]]) + "\n")
    with pytest.raises(DataError, match="out of order"):
        open_stream(root)
    (root / "rgb.txt").unlink()
    with pytest.raises(DataError, match="no recognisable sequence layout"):
        open_stream(root)


def test_nan_pose_names_the_file(layouts, tmp_path):
    import shutil

    root = tmp_path / "chess"
    shutil.copytree(layouts["7scenes"], root)
    (root / "seq-01" / "frame-000103.pose.txt").write_text("nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(DataError, match="frame-000103.pose.txt: contains NaN"):
        open_stream(root)


def test_shared_sevenscenes():
    root = shared_data("7scenes-redkitchen-0000-0399")
    stream = open_stream(root, resize=(320, 240))
    assert len(stream) == 400 and stream.timestamps[0] == 0 and stream.timestamps[-1] == 399
    assert np.isclose(stream.native_intrinsics.fx, 585.0) and np.isclose(stream.intrinsics.fx, 292.5)
    pose = stream.gt_poses()[0]
    assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-2)  # KinectFusion's, nearly orthonormal
    depth = stream.gt_depth(0)
    valid = depth[depth > 0]
    assert 0.3 < np.median(valid) < 5.0  # millimetres read as metres


def test_shared_kitti():
    root = shared_data("kitti-snippet-1")
    stream = open_stream(root)
    assert len(stream) == 51 and np.isclose(stream.intrinsics.fx, 707.0912)
    poses = stream.gt_poses()
    assert np.allclose(poses[0], np.eye(4), atol=1e-6)
    assert np.linalg.norm(poses[-1][:3, 3] - poses[0][:3, 3]) > 30  # about 60 m of driving, forward (+z)
    assert poses[-1][2, 3] > 30


def test_kitti_times_give_the_timestamps(layouts, tmp_path):
    import shutil

    root = tmp_path / "00"
    shutil.copytree(layouts["kitti"], root)
    count = len(list((root / "image_0").glob("*.png")))
    times = 0.103 * np.arange(count) + 0.5
    np.savetxt(root / "times.txt", times)
    assert np.allclose([r.timestamp for r in open_stream(root).records], times)
    np.savetxt(root / "times.txt", times[::-1])
    with pytest.raises(DataError, match="times.txt: expected one increasing time"):
        open_stream(root)
    np.savetxt(root / "times.txt", times[:3])
    with pytest.raises(DataError, match="frame 3 has no line in .*times.txt"):
        open_stream(root)
