"""Videos through PyAV: each frame at its presentation time (a variable frame rate, B-frames), the right frame after a
seek, and a damaged file named."""

from __future__ import annotations

import fractions

import numpy as np
import pytest

from dataparsers.detect import open_stream
from dataparsers.stream import DataError
from dataparsers.video import SequentialVideo, index_video

TIMES_MS = [0, 33, 70, 100, 166, 200, 240, 300, 333, 400, 420, 480, 533, 600]
"""Irregular frame times, as a phone records at a variable rate."""


def _level(i: int) -> int:
    return 10 + 17 * i


@pytest.fixture
def vfr_video(tmp_path):
    """An MPEG-4 video with B-frames and short groups of pictures; frame i is a flat grey of _level(i)."""
    import av

    path = tmp_path / "clip.mp4"
    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=30)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        stream.time_base = stream.codec_context.time_base = fractions.Fraction(1, 1000)
        stream.codec_context.max_b_frames, stream.codec_context.gop_size = 2, 5
        for i, t in enumerate(TIMES_MS):
            frame = av.VideoFrame.from_ndarray(np.full((48, 64, 3), _level(i), np.uint8), format="rgb24")
            frame.pts, frame.time_base = t, fractions.Fraction(1, 1000)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    (tmp_path / "calib.txt").write_text("50 50 31.5 23.5\n")
    return path


def test_frames_carry_their_presentation_times(vfr_video):
    stream = open_stream(vfr_video)
    assert len(stream) == len(TIMES_MS)
    assert np.allclose([r.timestamp for r in stream.records], np.array(TIMES_MS) / 1000, atol=1e-6)
    levels = [float(image.mean()) for _, image in stream]
    assert np.allclose(levels, [_level(i) for i in range(len(TIMES_MS))], atol=4)


def test_a_seek_gives_the_frame_asked_for(vfr_video):
    video = SequentialVideo(vfr_video)
    for i in (7, 2, 13, 0, 5, 6, 11, 10):  # out of order: every read but the sixth seeks
        assert abs(float(video.read(i).mean()) - _level(i)) < 4, i
    with pytest.raises(DataError, match="no frame 14"):
        video.read(14)
    video.close()


def test_a_damaged_video_is_named(vfr_video, tmp_path):
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(vfr_video.read_bytes()[:300])
    with pytest.raises(DataError, match="broken.mp4"):
        index_video(broken)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(DataError, match="empty.mp4: cannot open the video"):
        index_video(empty)


def _turned_video(path, rotation: float):
    """A 64x48 MPEG-4 video of 4 frames whose display matrix turns it `rotation` degrees counter-clockwise; each
    frame is dark with a bright block at its stored top-left corner."""
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        stream.set_display_rotation(rotation)
        image = np.full((48, 64, 3), 20, np.uint8)
        image[:16, :16] = 230
        for _ in range(4):
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return image


@pytest.mark.parametrize("rotation, size, corner", [(-90, (48, 64), (0, 1)), (90, (48, 64), (1, 0)),
                                                    (180, (64, 48), (1, 1))])
def test_a_turned_video_is_read_upright_as_players_show_it(tmp_path, rotation, size, corner):
    """A phone's portrait video is stored landscape with a display turn (-90 degrees: shown turned clockwise). Its
    frames are read turned as FFmpeg and players show them; the calibration is the upright frames'. corner: (row,
    column) half of the upright frame, 0 top / left, 1 bottom / right, that holds the stored top-left block."""
    import cv2

    path = tmp_path / "portrait.mp4"
    stored = _turned_video(path, rotation)
    w, h = size
    (tmp_path / "calib.txt").write_text(f"50 50 {(w - 1) / 2} {(h - 1) / 2}\n")
    stream = open_stream(path)
    assert (stream.intrinsics.width, stream.intrinsics.height) == (w, h)
    code = {-90: cv2.ROTATE_90_CLOCKWISE, 90: cv2.ROTATE_90_COUNTERCLOCKWISE, 180: cv2.ROTATE_180}[rotation]
    expected = cv2.rotate(stored, code)
    for i in range(len(stream)):
        image = stream.image(i)
        assert image.shape == (h, w, 3)
        assert np.abs(image.astype(float) - expected).mean() < 6
    grey = image[..., 0].astype(float)
    quarters = [[grey[r * h // 2:(r + 1) * h // 2, c * w // 2:(c + 1) * w // 2].mean() for c in (0, 1)] for r in (0, 1)]
    assert int(np.argmax(quarters)) == corner[0] * 2 + corner[1]


def test_a_turn_that_is_not_a_right_angle_is_read_as_stored_and_said(tmp_path, caplog):
    path = tmp_path / "tilted.mp4"
    stored = _turned_video(path, 30)
    (tmp_path / "calib.txt").write_text("50 50 31.5 23.5\n")
    with caplog.at_level("WARNING"):
        stream = open_stream(path)
        image = stream.image(0)
    assert image.shape == stored.shape and np.abs(image.astype(float) - stored).mean() < 6
    assert "not a multiple of 90" in caplog.text and "tilted.mp4" in caplog.text
