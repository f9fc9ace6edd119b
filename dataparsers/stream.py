"""The frame-stream interface every reader returns: ordered frames with timestamps and intrinsics, and ground truth
(poses, depth, mesh) carried only for evaluation and tests."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterator, Optional, Sequence

import cv2
import numpy as np

from dataparsers.errors import DataError
from dataparsers.image_files import read_image
from dataparsers.video import SequentialVideo

LOGGER = logging.getLogger(__name__)


def focal_from_fov(width: float, fov_deg: float) -> float:
    """The focal length (pixels) of a pinhole camera `width` pixels wide with a horizontal field of view of
    `fov_deg` degrees."""
    return float(width / (2 * math.tan(math.radians(fov_deg) / 2)))


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics at a given image size, with optional OpenCV distortion (k1 k2 p1 p2 [k3])."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: Optional[tuple[float, ...]] = None

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if self.width <= 0 or self.height <= 0 or not all(np.isfinite(values)) or self.fx <= 0 or self.fy <= 0:
            raise DataError(f"invalid intrinsics {self}")

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def resized(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same camera with the image resized to (width, height); pixel centres at integers."""
        sx, sy = width / self.width, height / self.height
        return replace(
            self,
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    def as_array(self) -> np.ndarray:
        """(4,) fx fy cx cy."""
        return np.array([self.fx, self.fy, self.cx, self.cy], np.float64)


def intrinsics_from(source: Path, width: int, height: int, fx, fy, cx, cy, distortion=None) -> Intrinsics:
    """Intrinsics read from `source`; an invalid value is reported against that file."""
    try:
        return Intrinsics(int(width), int(height), float(fx), float(fy), float(cx), float(cy), distortion)
    except DataError:
        raise DataError(f"{source}: invalid intrinsics fx={fx} fy={fy} cx={cx} cy={cy} at {width}x{height}") from None


@dataclass(frozen=True)
class FrameRecord:
    """One frame of a sequence on disk. Nothing is loaded until asked."""

    timestamp: float
    """The dataset's own timestamp, else the frame number in the file name."""
    image_path: Path
    depth_path: Optional[Path] = None
    """Ground-truth depth image (evaluation only)."""
    gt_world_from_cam: Optional[np.ndarray] = None
    """(4, 4) ground-truth camera-to-world, OpenCV axes (evaluation only); None where the dataset has none."""
    video_index: Optional[int] = None
    """Frame number inside a video file, where image_path is a video."""


@dataclass
class FrameStream:
    """An ordered, calibrated monocular sequence.

    Images come out as (H, W, 3) uint8 RGB at `intrinsics`' size, undistorted where the dataset has distortion.
    """

    name: str
    root: Path
    records: list[FrameRecord]
    native_intrinsics: Intrinsics
    """Intrinsics at the size of the files on disk."""
    depth_scale: float = 1.0
    """Depth image value per metre."""
    invalid_depth_values: tuple[int, ...] = (0,)
    gt_mesh_path: Optional[Path] = None
    resize: Optional[tuple[int, int]] = None
    """(width, height) to resize every frame to, or None for the native size."""
    skip_bad_frames: bool = False
    """`image_or_skip` returns None (and logs the file and the problem) for a frame that cannot be read."""
    _undistort_maps: Optional[tuple[np.ndarray, np.ndarray]] = field(default=None, repr=False)
    _video: Optional[SequentialVideo] = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not self.records:
            raise DataError(f"{self.root}: no frames found")
        stamps = np.array([r.timestamp for r in self.records])
        if np.any(np.diff(stamps) <= 0):
            bad = int(np.argmax(np.diff(stamps) <= 0))
            raise DataError(
                f"{self.records[bad + 1].image_path}: timestamp {stamps[bad + 1]} is not after the previous frame's "
                f"{stamps[bad]} (timestamps out of order)"
            )

    @property
    def intrinsics(self) -> Intrinsics:
        """Intrinsics of the frames as they come out (after undistortion and resize; distortion removed)."""
        native = replace(self.native_intrinsics, distortion=None)
        if self.resize is None:
            return native
        return native.resized(*self.resize)

    def __len__(self) -> int:
        return len(self.records)

    @property
    def timestamps(self) -> np.ndarray:
        return np.array([r.timestamp for r in self.records], np.float64)

    @property
    def has_gt_poses(self) -> bool:
        return any(r.gt_world_from_cam is not None for r in self.records)

    @property
    def has_gt_depth(self) -> bool:
        return any(r.depth_path is not None for r in self.records)

    def gt_poses(self) -> np.ndarray:
        """(N, 4, 4) ground-truth camera-to-world; NaN where a frame has none."""
        out = np.full((len(self), 4, 4), np.nan)
        for i, r in enumerate(self.records):
            if r.gt_world_from_cam is not None:
                out[i] = r.gt_world_from_cam
        return out

    def select(self, start: int = 0, end: Optional[int] = None, stride: int = 1) -> "FrameStream":
        """The frames [start:end:stride] (positions in this stream)."""
        if stride < 1:
            raise DataError(f"{self.root}: stride must be at least 1, got {stride}")
        return replace(self, records=self.records[start:end:stride], _undistort_maps=None, _video=None)

    def resized(self, width: int, height: int) -> "FrameStream":
        if width <= 0 or height <= 0:
            raise DataError(f"{self.root}: cannot resize to {width}x{height}")
        return replace(self, resize=(width, height), _undistort_maps=None, _video=None)

    # ---- loading -------------------------------------------------------------------------------------------------

    def _read_raw(self, record: FrameRecord) -> np.ndarray:
        if record.video_index is not None:
            if self._video is None or self._video.path != record.image_path:
                self._video = SequentialVideo(record.image_path)
            return self._video.read(record.video_index)
        if not record.image_path.is_file():
            raise DataError(f"{record.image_path}: image listed but missing")
        try:
            image = read_image(record.image_path, cv2.IMREAD_COLOR)
        except ValueError as err:
            raise DataError(f"{record.image_path}: {err}") from None
        return image[..., ::-1]

    def image(self, i: int) -> np.ndarray:
        """Frame i as (H, W, 3) uint8 RGB, undistorted and resized."""
        record = self.records[i]
        image = self._read_raw(record)
        native = self.native_intrinsics
        if image.shape[:2] != (native.height, native.width):
            raise DataError(
                f"{record.image_path}: image is {image.shape[1]}x{image.shape[0]}, but the sequence's frames are "
                f"{native.width}x{native.height} (frames of different sizes)"
            )
        if native.distortion is not None and any(abs(d) > 0 for d in native.distortion):
            if self._undistort_maps is None:
                K = native.K()
                self._undistort_maps = cv2.initUndistortRectifyMap(
                    K, np.array(native.distortion), None, K, (native.width, native.height), cv2.CV_32FC1
                )
            image = cv2.remap(image, *self._undistort_maps, interpolation=cv2.INTER_LINEAR)
        if self.resize is not None and self.resize != (native.width, native.height):
            image = cv2.resize(image, self.resize, interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(image)

    def image_or_skip(self, i: int) -> Optional[np.ndarray]:
        """Frame i as `image` gives it; where it cannot be read, None (logged) if `skip_bad_frames`, else the
        `DataError`."""
        try:
            return self.image(i)
        except DataError as err:
            if not self.skip_bad_frames:
                raise
            LOGGER.warning("skipping frame %d: %s", i, err)
            return None

    def gt_depth(self, i: int) -> Optional[np.ndarray]:
        """Ground-truth z-depth of frame i in metres (H, W) float32 at the output size; 0 where invalid."""
        record = self.records[i]
        if record.depth_path is None:
            return None
        if not record.depth_path.is_file():
            raise DataError(f"{record.depth_path}: depth image listed but missing")
        try:
            raw = read_image(record.depth_path, cv2.IMREAD_ANYDEPTH)
        except ValueError as err:
            raise DataError(f"{record.depth_path}: depth image: {err}") from None
        invalid = np.isin(raw, self.invalid_depth_values)
        depth = raw.astype(np.float32) / self.depth_scale
        depth[invalid] = 0.0
        size = (self.intrinsics.width, self.intrinsics.height)
        if size != (depth.shape[1], depth.shape[0]):  # resized frames, or a depth camera of another size
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        return depth

    def __iter__(self) -> Iterator[tuple[float, np.ndarray]]:
        """Yields (timestamp, image) in order."""
        for i, record in enumerate(self.records):
            yield record.timestamp, self.image(i)


def read_numbers(path: Path, counts: Sequence[int]) -> np.ndarray:
    """Reads the whitespace-separated numbers of a small text file and checks how many there are."""
    if not path.is_file():
        raise DataError(f"{path}: file missing")
    try:
        values = np.array([float(x) for x in path.read_text().replace(",", " ").split()], np.float64)
    except (ValueError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: not a list of numbers ({err})") from None
    if len(values) not in counts:
        raise DataError(f"{path}: expected {' or '.join(map(str, counts))} numbers, found {len(values)}")
    if not np.all(np.isfinite(values)):
        raise DataError(f"{path}: contains NaN or infinite values")
    return values


def check_pose(pose: np.ndarray, source: str) -> np.ndarray:
    """Checks that a (4, 4) camera-to-world is finite and rigid; raises naming `source`."""
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise DataError(f"{source}: pose is not a finite 4x4 matrix")
    rot = pose[:3, :3]
    if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-2 or abs(np.linalg.det(rot) - 1) > 1e-2:
        raise DataError(f"{source}: pose's rotation is not orthonormal")
    return pose


def frame_number(path: Path) -> int:
    """The frame number in a file name: 'frame-000400.color.png' -> 400, 'frame000012.jpg' -> 12, '000012.png' -> 12."""
    import re

    digits = re.findall(r"\d+", path.name)
    if not digits:
        raise DataError(f"{path}: no frame number in the file name")
    return int(digits[0])
