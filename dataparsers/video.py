"""Video files through PyAV (FFmpeg): each frame's presentation time, so that a variable frame rate is right, frames
decoded in order with a seek only where a frame out of order is asked for, and turned upright where the file says
it is shown turned (a phone's portrait video), as FFmpeg and players show it."""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from dataparsers.errors import DataError

LOGGER = logging.getLogger(__name__)


@dataclass(frozen=True)
class VideoIndex:
    """A video's frames in presentation order: pts (N,) in the stream's time base, seconds (N,), and the size of the
    frames as shown (upright)."""

    pts: np.ndarray
    seconds: np.ndarray
    width: int
    height: int
    turn: int = 0
    """Degrees (0, 90, 180, 270) each decoded frame is turned counter-clockwise to be shown upright: the rotation of
    the file's display matrix."""


def display_turn(rotation: float, path: Path) -> int:
    """The display matrix's counter-clockwise `rotation` (degrees, PyAV's `VideoFrame.rotation`) as 0, 90, 180 or
    270; 0, with a warning, for an angle that is not a multiple of 90 degrees (the frames are then read as stored)."""
    turn = round(rotation / 90.0)
    if abs(rotation - 90.0 * turn) > 1.0:
        LOGGER.warning("%s: the video says it is shown turned by %.1f degrees, not a multiple of 90: its frames are "
                       "read as stored", path, rotation)
        return 0
    return int(turn % 4) * 90


def upright(image: np.ndarray, turn: int) -> np.ndarray:
    """(H, W, 3) a decoded frame -> the frame turned `turn` degrees counter-clockwise (0, 90, 180 or 270)."""
    if turn == 0:
        return image
    import cv2

    code = {90: cv2.ROTATE_90_COUNTERCLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_CLOCKWISE}[turn]
    return cv2.rotate(image, code)


def _open(path: Path):
    import av

    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as err:
        raise DataError(f"{path}: cannot open the video ({err})") from None
    if not container.streams.video:
        container.close()
        raise DataError(f"{path}: no video stream in the file")
    return container, container.streams.video[0]


def index_video(path: Path) -> VideoIndex:
    """Reads the packets' presentation times (no decoding), in order. Packets without a time (some AVI files) get
    times from the frame rate. Read once per file version: the reader and each opened `SequentialVideo` share it."""
    stat = Path(path).stat() if Path(path).is_file() else None
    if stat is None:
        return _index_video(str(path), 0, 0)
    return _index_video(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=16)
def _index_video(path_text: str, mtime_ns: int, size: int) -> VideoIndex:  # noqa: ARG001 - the cache's key
    import av

    path = Path(path_text)

    container, stream = _open(path)
    try:
        stamps = []
        try:
            for packet in container.demux(stream):
                if packet.size == 0:
                    continue  # the demuxer's end marker
                stamps.append(packet.pts if packet.pts is not None else packet.dts)
        except av.FFmpegError as err:
            raise DataError(f"{path}: the video is damaged after {len(stamps)} frames ({err})") from None
        width, height = stream.codec_context.width, stream.codec_context.height
        time_base = float(stream.time_base) if stream.time_base else None
        rate = float(stream.average_rate) if stream.average_rate else None
        turn = _first_frame_turn(container, stream, path)
    finally:
        container.close()
    if turn in (90, 270):
        width, height = height, width
    if turn:
        LOGGER.info("%s: shown turned by %d degrees; its frames are read upright (%dx%d), as players show them",
                    path, turn, width, height)
    if not stamps:
        raise DataError(f"{path}: the video has no frames")
    if any(s is None for s in stamps) or time_base is None:
        if rate is None:
            raise DataError(f"{path}: the video's frames carry no times and it states no frame rate")
        pts = np.arange(len(stamps), dtype=np.int64)
        return VideoIndex(pts, pts / rate, width, height, turn)
    pts = np.sort(np.array(stamps, dtype=np.int64))
    if np.any(np.diff(pts) <= 0):
        raise DataError(f"{path}: two frames share a presentation time (pts {pts[np.argmax(np.diff(pts) <= 0)]})")
    return VideoIndex(pts, pts * time_base, width, height, turn)


def _first_frame_turn(container, stream, path: Path) -> int:
    """The display turn (`display_turn`) of the video's first decoded frame, 0 where none decodes here (the reads
    then say what is wrong)."""
    import av

    try:
        container.seek(0, stream=stream)
        frame = next(container.decode(stream), None)
    except av.FFmpegError:
        return 0
    return 0 if frame is None else display_turn(float(getattr(frame, "rotation", 0) or 0.0), path)  # (PyAV >= 13)


class SequentialVideo:
    """An open video that decodes its frames in order and seeks only when asked for another frame than the next."""

    def __init__(self, path: Path, index: Optional[VideoIndex] = None):
        self.path = Path(path)
        self.index = index or index_video(self.path)
        self.container, self.stream = _open(self.path)
        self.stream.thread_type = "AUTO"
        self._frames: Optional[Iterator] = None
        self.next_index = 0

    def read(self, i: int) -> np.ndarray:
        """Frame i (presentation order) as (H, W, 3) uint8 RGB, upright (`VideoIndex.turn`)."""
        import av

        if not 0 <= i < len(self.index.pts):
            raise DataError(f"{self.path}: no frame {i} (the video has {len(self.index.pts)})")
        target = int(self.index.pts[i])
        try:
            if self._frames is None or i != self.next_index:
                self._frames = self._decode_from_before(i)
            for frame in self._frames:
                pts = frame.pts if frame.pts is not None else target
                if pts < target:
                    continue  # decoding on from the keyframe before the one asked for
                self.next_index = i + 1
                return upright(frame.to_ndarray(format="rgb24"), self.index.turn)
        except av.FFmpegError as err:
            self._frames = None
            raise DataError(f"{self.path}: cannot decode frame {i} of the video ({err})") from None
        self._frames = None
        raise DataError(f"{self.path}: cannot decode frame {i} of the video (the file ends before it)")

    def _decode_from_before(self, i: int) -> Iterator:
        """Decoded frames from a keyframe at or before frame i. FFmpeg seeks by decoding time, so where the keyframe
        it lands on is shown after frame i (B-frames), it seeks again from further back."""
        import itertools

        target, back = int(self.index.pts[i]), 1
        while True:
            j = max(0, i - back)
            self.container.seek(int(self.index.pts[j]), stream=self.stream, backward=True, any_frame=False)
            frames = self.container.decode(self.stream)
            first = next(frames, None)
            if first is None or first.pts is None or first.pts <= target or j == 0:
                return itertools.chain([first] if first is not None else [], frames)
            back *= 2

    def close(self) -> None:
        self.container.close()
