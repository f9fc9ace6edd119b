"""Which frames of a sequence are read, and at what size: the options `nerfvo-track` and `ns-train nerfvo` share."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

from dataparsers.detect import Format, open_stream
from dataparsers.stream import FrameStream


@dataclass
class FrameSelection:
    """The layout, calibration and frames of a sequence to read."""

    format: Format = "auto"
    """Dataset layout; 'auto' detects it from the folder's contents."""
    calibration: Optional[Path] = None
    """Calibration file (fx fy cx cy [k1 k2 p1 p2 [k3]]) for an image folder or a video; default: calib.txt beside
    the frames."""
    fov: Optional[float] = None
    """Horizontal field of view (degrees) of an image folder or a video without a calibration file: pinhole
    intrinsics centred on the image (else a JPEG's EXIF 35 mm focal length is used, said in a warning)."""
    start: int = 0
    """First frame (position in the sequence)."""
    end: Optional[int] = None
    """One past the last frame; None for all."""
    stride: int = 1
    """Take every stride-th frame."""
    resize: Optional[Tuple[int, int]] = None
    """Resize frames to (width, height); the intrinsics are scaled alike."""
    skip_bad_frames: bool = False
    """Go on past a frame that cannot be read (truncated, corrupt, missing), logging it and marking it lost, instead
    of stopping there."""

    def open_stream(self, data: Path) -> FrameStream:
        """The selected frames of the sequence at `data`; a `DataError` names the file and the problem."""
        stream = open_stream(data, self.format, self.start, self.end, self.stride, self.resize, self.calibration,
                             self.fov)
        stream.skip_bad_frames = self.skip_bad_frames
        return stream
