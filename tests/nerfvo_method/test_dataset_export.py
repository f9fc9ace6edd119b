"""`write_dataset`: a nerfstudio dataset from frames; an export into a folder that holds an earlier one."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from nerfvo_method.dataset_export import DatasetFrame, write_dataset


def _frames(positions, with_depth):
    rng = np.random.default_rng(0)
    return [DatasetFrame(p, 0.1 * p, np.eye(4), rng.integers(0, 255, (16, 24, 3), dtype=np.uint8),
                         np.full((16, 24), 2.0) if with_depth else None) for p in positions]


def test_a_second_export_leaves_only_what_its_transforms_list(tmp_path):
    """Frames 0-5 with depth, then frames 0, 2, 4 without: the images and depths of the first that the second does
    not list are removed, a file of the user's own is kept."""
    out = tmp_path / "dataset"
    write_dataset(out, [20.0, 20.0, 12.0, 8.0], _frames(range(6), True))
    assert len(list((out / "depth").glob("*.png"))) == 6 == len(list((out / "images_4").glob("*.png")))
    (out / "images" / "notes.png").write_bytes(b"the user's")
    write_dataset(out, [20.0, 20.0, 12.0, 8.0], _frames([0, 2, 4], False))
    listed = {f["file_path"] for f in json.loads((out / "transforms.json").read_text())["frames"]}
    assert listed == {f"images/frame_{p:06d}.png" for p in (0, 2, 4)}
    for folder in ("images", "images_2", "images_4"):
        names = sorted(p.name for p in (out / folder).glob("frame_*.png"))
        assert names == [f"frame_{p:06d}.png" for p in (0, 2, 4)], folder
    for folder in ("depth", "depths_2", "depths_4"):
        assert not list((out / folder).glob("frame_*.png")), folder
    assert (out / "images" / "notes.png").read_bytes() == b"the user's"


def test_the_point_cloud_reads_back_through_open3d_as_nerfstudio_reads_it(tmp_path):
    """sparse_pc.ply as nerfstudio's dataparser loads it (Open3D's reader): the same points (to float32) and colours,
    in order."""
    import open3d as o3d

    from nerfvo_method.dataset_export import write_point_cloud

    rng = np.random.default_rng(3)
    points = rng.normal(0.0, 5.0, (500, 3))
    colours = rng.integers(0, 256, (500, 3), dtype=np.uint8)
    write_point_cloud(tmp_path / "sparse_pc.ply", points, colours)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "sparse_pc.ply"))
    assert np.allclose(np.asarray(cloud.points), points.astype(np.float32), rtol=0, atol=0)
    assert np.array_equal(np.round(np.asarray(cloud.colors) * 255.0).astype(np.uint8), colours)


def test_images_written_during_tracking_make_the_same_dataset(tiny_sequence, tmp_path):
    """`FrameImageWriter`'s image files, then `write_dataset` given them: the same transforms.json and the same files,
    byte for byte, as `write_dataset` writing every image itself."""
    from dataparsers.detect import open_stream
    from nerfvo_method.dataset_images import FrameImageWriter, copyable_source

    stream = open_stream(tiny_sequence)
    intrinsics = [stream.intrinsics.fx, stream.intrinsics.fy, stream.intrinsics.cx, stream.intrinsics.cy]
    writer = FrameImageWriter(tmp_path / "during", stream, range(0, len(stream), 2)).start()
    assert writer.suffix == ".jpg"  # the sequence's frames are JPEG files
    assert writer.wait(60)
    written = writer.stop()
    assert sorted(written) == list(range(0, len(stream), 2))
    assert set(written.values()) == {(stream.intrinsics.width, stream.intrinsics.height)}
    for out, images_written in ((tmp_path / "during", written), (tmp_path / "after", {})):
        frames = [DatasetFrame(p, 0.1 * p, np.eye(4), None if p in images_written else stream.image(p),
                               source=copyable_source(stream, p)) for p in range(0, len(stream), 2)]
        write_dataset(out, intrinsics, frames, images_written=images_written, suffix=writer.suffix)
    files = sorted(p.relative_to(tmp_path / "after") for p in (tmp_path / "after").rglob("*") if p.is_file())
    assert len(files) == 1 + 3 * len(written)
    assert files == sorted(p.relative_to(tmp_path / "during") for p in (tmp_path / "during").rglob("*") if p.is_file())
    for name in files:
        assert (tmp_path / "during" / name).read_bytes() == (tmp_path / "after" / name).read_bytes(), name


def test_a_frame_that_cannot_be_read_is_left_to_the_end_s_writing(tiny_sequence, tmp_path):
    """The writer ends quietly at an unreadable frame, with the frames before it written; the end's writing is what
    names the file."""
    import shutil

    from dataparsers.detect import open_stream
    from dataparsers.stream import DataError
    from nerfvo_method.dataset_images import FrameImageWriter

    root = shutil.copytree(tiny_sequence, tmp_path / "seq")
    stream = open_stream(root)
    bad = stream.records[5].image_path
    bad.write_bytes(bad.read_bytes()[:40])
    writer = FrameImageWriter(tmp_path / "out", stream, range(len(stream))).start()
    assert writer.wait(60)
    assert sorted(writer.stop()) == [0, 1, 2, 3, 4]
    with pytest.raises(DataError, match=bad.name):
        stream.image(5)


def test_the_writer_does_not_report_a_frame_the_tracker_skips(tiny_sequence, tmp_path, caplog):
    """With --skip-bad-frames the tracker's process reports the skipped frame; the writer says nothing of it (it would
    be reported twice) and ends there, leaving the rest to the end's writing."""
    import logging
    import shutil

    from dataparsers.detect import open_stream
    from nerfvo_method.dataset_images import FrameImageWriter

    root = shutil.copytree(tiny_sequence, tmp_path / "seq")
    stream = open_stream(root)
    stream.skip_bad_frames = True
    bad = stream.records[5].image_path
    bad.write_bytes(bad.read_bytes()[:40])
    with caplog.at_level(logging.INFO):
        writer = FrameImageWriter(tmp_path / "out", stream, range(len(stream))).start()
        assert writer.wait(60)
    assert sorted(writer.stop()) == [0, 1, 2, 3, 4]
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_the_images_keep_the_input_s_format_and_a_re_export_in_the_other_leaves_no_stale_image(tiny_sequence, tmp_path):
    """Frames read from JPEG files or a video are written as JPEG (as ns-process-data keeps JPEG files), close to the
    frames as read; PNG files as PNG; depths always as 16-bit PNG. Exported again as PNG, no JPEG image is left."""
    import cv2

    from dataparsers.detect import open_stream
    from dataparsers.stream import FrameRecord
    from nerfvo_method.dataset_images import image_suffix

    stream = open_stream(tiny_sequence)
    assert image_suffix(stream) == ".jpg"
    png_records = [FrameRecord(0.0, tmp_path / "a.png"), FrameRecord(1.0, tmp_path / "b.JPG")]
    video_records = [FrameRecord(float(i), tmp_path / "clip.mp4", video_index=i) for i in range(2)]
    assert image_suffix(SimpleNamespace(records=png_records)) == ".png"
    assert image_suffix(SimpleNamespace(records=video_records)) == ".jpg"
    assert image_suffix(SimpleNamespace(records=[FrameRecord(0.0, tmp_path / "a.JPEG")])) == ".jpg"
    assert image_suffix(SimpleNamespace(records=[FrameRecord(0.0, tmp_path / "a.png"), *video_records])) == ".png"

    out = tmp_path / "dataset"
    intrinsics = [stream.intrinsics.fx, stream.intrinsics.fy, stream.intrinsics.cx, stream.intrinsics.cy]
    frames = [DatasetFrame(p, 0.1 * p, np.eye(4), stream.image(p), np.full(stream.image(p).shape[:2], 1.5))
              for p in range(4)]
    transforms = json.loads(write_dataset(out, intrinsics, frames, [], suffix=".jpg").read_text())
    assert [f["file_path"] for f in transforms["frames"]] == [f"images/frame_{p:06d}.jpg" for p in range(4)]
    assert [f["depth_file_path"] for f in transforms["frames"]] == [f"depth/frame_{p:06d}.png" for p in range(4)]
    for frame in frames:
        image = cv2.cvtColor(cv2.imread(str(out / f"images/frame_{frame.position:06d}.jpg")), cv2.COLOR_BGR2RGB)
        assert np.abs(image.astype(float) - frame.image).mean() < 3.0  # JPEG at quality 95
        depth = cv2.imread(str(out / f"depth/frame_{frame.position:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and (depth == 1500).all()
    assert len(list((out / "images_4").glob("frame_*.jpg"))) == 4

    write_dataset(out, intrinsics, frames[:2], [], suffix=".png")
    for folder in ("images", "images_2", "images_4"):
        assert sorted(p.name for p in (out / folder).iterdir()) == ["frame_000000.png", "frame_000001.png"], folder
    assert sorted(p.name for p in (out / "depth").iterdir()) == ["frame_000000.png", "frame_000001.png"]
    with pytest.raises(ValueError, match="image suffix"):
        write_dataset(out, intrinsics, frames[:1], [], suffix=".tif")


def test_jpeg_frames_given_as_stored_are_copied_and_the_others_encoded(tiny_sequence, tmp_path):
    """The full-size image of a JPEG frame that the stream gives as stored is the input file, byte for byte (as
    ns-process-data copies it), its downscaled copies encoded from it; a resized stream's frames, and a file with an
    EXIF turn (OpenCV turns its pixels, nerfstudio would not), are encoded from the frame."""
    import cv2
    from PIL import Image

    from dataparsers.detect import open_stream
    from nerfvo_method.dataset_export import tracked_frames
    from nerfvo_method.dataset_images import copyable_source

    stream = open_stream(tiny_sequence)
    files = [r.image_path for r in stream.records]
    assert [copyable_source(stream, p) for p in range(3)] == files[:3]
    resized = stream.resized(32, 24)
    assert copyable_source(resized, 0) is None
    out = tmp_path / "dataset"
    frames = [DatasetFrame(p, 0.1 * p, np.eye(4), stream.image(p), source=copyable_source(stream, p)) for p in (0, 1)]
    frames.append(DatasetFrame(2, 0.2, np.eye(4), resized.image(2), source=copyable_source(resized, 2)))
    write_dataset(out, [20.0, 20.0, 12.0, 8.0], frames, [], suffix=".jpg")
    for p in (0, 1):
        assert (out / f"images/frame_{p:06d}.jpg").read_bytes() == files[p].read_bytes()
        small = cv2.imread(str(out / f"images_2/frame_{p:06d}.jpg"))
        assert small.shape[:2] == (stream.intrinsics.height // 2, stream.intrinsics.width // 2)
    encoded = cv2.imread(str(out / "images/frame_000002.jpg"))
    assert encoded.shape[:2] == (24, 32)

    turned = tmp_path / "turned"
    turned.mkdir()
    for name in ("cam.json", "traj.txt"):
        (turned / name).write_bytes((tiny_sequence / name).read_bytes())
    (turned / "results").mkdir()
    for path in files:
        exif = Image.Exif()
        exif[0x0112] = 1 if path != files[0] else 3  # the first frame stored upside down, turned by its EXIF
        Image.open(path).save(turned / "results" / path.name, exif=exif, quality=95)
    turned_stream = open_stream(turned)
    assert copyable_source(turned_stream, 0) is None
    assert copyable_source(turned_stream, 1) == turned / "results" / files[1].name
    run = tmp_path / "run"
    run.mkdir()
    from tracker.trajectory_io import write_tum

    write_tum(run / "trajectory_tracking.txt", np.array([r.timestamp for r in turned_stream.records]),
              np.tile(np.eye(4), (len(turned_stream), 1, 1)))
    chosen = list(tracked_frames(run, turned_stream, "tracking", 1))
    assert chosen[0].source is None and chosen[1].source == turned / "results" / files[1].name
