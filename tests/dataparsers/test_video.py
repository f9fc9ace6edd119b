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
