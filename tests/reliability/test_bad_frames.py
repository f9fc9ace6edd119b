"""Truncated and corrupt frames are named, never decoded into partial images (OpenCV does that without a word)."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from conftest import run_command
from dataparsers.detect import open_stream
from dataparsers.image_files import read_image, truncation
from dataparsers.stream import DataError


def _encoded(ext: str) -> bytes:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    ok, data = cv2.imencode(ext, image)
    assert ok
    return data.tobytes()


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_a_truncated_image_is_refused_and_a_complete_one_decodes(ext, tmp_path):
    data = _encoded(ext)
    assert truncation(data) is None
    cut = data[: len(data) // 2]
    assert cv2.imdecode(np.frombuffer(cut, np.uint8), cv2.IMREAD_COLOR) is not None or ext == ".png"  # OpenCV's way
    assert "truncated" in truncation(cut)
    path = tmp_path / f"frame{ext}"
    path.write_bytes(cut)
    with pytest.raises(ValueError, match="truncated"):
        read_image(path)
    path.write_bytes(data)
    assert read_image(path).shape == (48, 64, 3)
    path.write_bytes(data + b"\0" * 16)  # bytes after the end marker (some cameras append data) are accepted
    assert read_image(path).shape == (48, 64, 3)


def test_a_jpeg_cut_after_its_thumbnail_is_still_refused(tmp_path):
    """An EXIF thumbnail carries its own end marker; the check looks for one after the main image's scan."""
    thumbnail = _encoded(".jpg")
    main = _encoded(".jpg")
    app1 = b"\xff\xe1" + (len(thumbnail) + 2).to_bytes(2, "big") + thumbnail
    data = main[:2] + app1 + main[2:]
    assert truncation(data) is None
    assert "truncated" in truncation(data[: len(data) - 200])


def test_a_truncated_frame_in_a_sequence_names_the_file(tiny_sequence, tmp_path):
    root = tmp_path / "seq"
    shutil.copytree(tiny_sequence, root)
    frame = sorted((root / "results").glob("frame*.jpg"))[5]
    frame.write_bytes(frame.read_bytes()[:400])  # as `head -c 400`
    stream = open_stream(root)
    stream.image(4)
    with pytest.raises(DataError, match=f"{frame.name}: a truncated JPEG"):
        stream.image(5)


def test_nerfvo_track_stops_at_a_truncated_frame_with_its_name(tiny_sequence, tmp_path):
    root = tmp_path / "seq"
    shutil.copytree(tiny_sequence, root)
    frame = sorted((root / "results").glob("frame*.jpg"))[10]
    frame.write_bytes(frame.read_bytes()[:400])
    out = tmp_path / "traj.txt"
    result = run_command(["nerfvo-track", str(root), "--out", str(out)], cwd=tmp_path)
    assert result.returncode != 0 and f"{frame.name}: a truncated JPEG" in result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    assert np.loadtxt(out).shape == (10, 8)  # the poses before the bad frame are written


def test_ns_train_says_a_bad_frame_once_and_keeps_what_it_tracked(tiny_sequence, tmp_path):
    import json

    root = tmp_path / "seq"
    shutil.copytree(tiny_sequence, root)
    frame = sorted((root / "results").glob("frame*.jpg"))[6]
    frame.write_bytes(frame.read_bytes()[:400])
    result = run_command(["ns-train", "nerfvo", "--data", str(root), "--max-num-iterations", "1", "--vis",
                          "tensorboard", "--output-dir", str(tmp_path / "runs"), "--experiment-name", "t",
                          "--timestamp", "run"], cwd=tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode != 0 and "Traceback" not in output
    assert output.count(f"{frame.name}: a truncated JPEG") == 1, output[-3000:]
    run = tmp_path / "runs" / "t" / "nerfvo" / "run"
    assert np.loadtxt(run / "trajectory_tracking.txt").shape == (6, 8)
    assert json.loads((run / "runtime_tracking.json").read_text())["tracking_frames"] == 6
    # the folder says that the run failed, and why; its log has the tracker's and the trainer's lines, timed
    assert f"{frame.name}: a truncated JPEG" in (run / "failed.txt").read_text()
    log = (run / "nerfvo.log").read_text()
    assert "the run failed" in log and "nerfvo-tracker" in log
    assert all(line[:4].isdigit() for line in log.splitlines() if line.strip())


def _with_bad_frames(tiny_sequence, tmp_path, positions):
    root = tmp_path / "seq"
    shutil.copytree(tiny_sequence, root)
    frames = sorted((root / "results").glob("frame*.jpg"))
    for i in positions:
        frames[i].write_bytes(frames[i].read_bytes()[:400])
    return root, [frames[i] for i in positions]


def test_nerfvo_track_skips_bad_frames_when_asked_and_lists_them(tmp_path):
    from dataparsers.synthetic.writer import generate_sequence

    sequence = generate_sequence(tmp_path / "longer", num_frames=24, width=64, height=48, seed=3)
    root, bad = _with_bad_frames(sequence, tmp_path, [12, 15])
    out = tmp_path / "traj.txt"
    result = run_command(["nerfvo-track", str(root), "--out", str(out), "--skip-bad-frames"], cwd=tmp_path,
                         env_extra={"COLUMNS": "400"})  # the log's lines unwrapped
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Traceback" not in result.stdout + result.stderr
    for position, frame in zip([12, 15], bad):
        assert f"skipping frame {position}: {frame}: a truncated JPEG" in result.stdout
    assert "2 frames could not be read and were skipped (marked lost): positions 12, 15" in result.stdout
    assert "(2 unreadable, skipped)" in result.stdout
    rows = np.loadtxt(out)
    assert rows.shape == (24, 8) and np.isfinite(rows).all()
    lost_line = next(line for line in out.read_text().splitlines() if line.startswith("# tracking lost"))
    stamps = open_stream(root).timestamps
    assert f"{stamps[12]:.6f}" in lost_line and f"{stamps[15]:.6f}" in lost_line
