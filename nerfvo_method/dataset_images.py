"""The dataset's image files: their names and format (JPEG for JPEG files, copied or encoded, and for videos; PNG
for PNG files), each frame at full size and downscaled as ns-process-data writes them, and the thread that writes
them while the frames are tracked (`FrameImageWriter`)."""

from __future__ import annotations

import logging
import shutil
import threading
from pathlib import Path
from typing import Iterable, Optional

import cv2
import numpy as np

LOGGER = logging.getLogger("nerfvo")
DOWNSCALES = (2, 4)
"""The downscaled image copies written beside images/ (images_2/, images_4/), as ns-process-data writes them."""
IMAGE_FOLDERS = ("images", *(f"images_{f}" for f in DOWNSCALES))
"""The image folders at factors 1, *DOWNSCALES (nerfstudio reads images_F/ for --downscale-factor F)."""
FRAME_FILES = "frame_[0-9][0-9][0-9][0-9][0-9][0-9].*"
"""The glob of the frame files `frame_file_name` names (frame_NNNNNN.png or .jpg, NNNNNN the stream position)."""
IMAGE_SUFFIXES = (".png", ".jpg")
"""The suffixes of the dataset's image files: PNG (lossless; depths always), or JPEG for frames read from JPEG files
or a video."""
JPEG_QUALITY = 95
"""The quality of the dataset's JPEG images (OpenCV's default)."""


def frame_file_name(position: int, suffix: str = ".png") -> str:
    """The file name of stream position `position`'s image (of `suffix`) or depth (PNG) in the dataset's folders."""
    return f"frame_{position:06d}{suffix}"


def image_suffix(stream) -> str:
    """".jpg" where every frame of `stream` is read from a JPEG file (as ns-process-data keeps the input's format: as
    PNG, 1920x1440 frames took five times the JPEG's space, and a 320x240 frame seven times as long to write) or from
    a video (already lossy: a 1920x1440 frame took 100 ms to write as PNG at three sizes, 11 ms as JPEG, and 3.0
    against 0.52 MB), else ".png" (PNG files: lossless)."""
    jpeg = all(r.video_index is not None or r.image_path.suffix.lower() in (".jpg", ".jpeg") for r in stream.records)
    return ".jpg" if jpeg else ".png"


def copyable_source(stream, position: int) -> Optional[Path]:
    """The JPEG file of `stream`'s frame at `position` where the dataset's full-size image can be a copy of it, as
    ns-process-data copies its images (no generation loss, no encoding): the stream gives the file's pixels as they
    are (no undistortion, no resize), in RGB, and the file has no EXIF turn (OpenCV turns the pixels by it, nerfstudio
    reads them as stored). None otherwise (the image is encoded from the frame)."""
    record, native = stream.records[position], stream.native_intrinsics
    if record.video_index is not None or record.image_path.suffix.lower() not in (".jpg", ".jpeg"):
        return None
    if stream.resize not in (None, (native.width, native.height)) or any(abs(d) > 0 for d in native.distortion or ()):
        return None
    from PIL import Image

    try:
        with Image.open(record.image_path) as file:  # (the header alone)
            if file.mode != "RGB" or file.size != (native.width, native.height) or file.getexif().get(0x0112, 1) != 1:
                return None
    except (OSError, ValueError, SyntaxError):
        return None
    return record.image_path


def write_frame_images(out: Path, position: int, image: np.ndarray, suffix: str = ".png",
                       source: Optional[Path] = None) -> tuple[int, int]:
    """Writes one frame's (H, W, 3) uint8 RGB image into the dataset `out` as `suffix` (".png" or ".jpg") at full size
    (a copy of `source`, a JPEG file with the image's pixels, where given with ".jpg") and at each of `DOWNSCALES`
    (the folders exist); returns its (width, height)."""
    if suffix not in IMAGE_SUFFIXES:
        raise ValueError(f"image suffix {suffix!r}: expected one of {IMAGE_SUFFIXES}")
    name = frame_file_name(position, suffix)
    options = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if suffix == ".jpg" else []
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    size = bgr.shape[1], bgr.shape[0]
    if source is not None and suffix == ".jpg":
        shutil.copyfile(source, out / IMAGE_FOLDERS[0] / name)
    elif not cv2.imwrite(str(out / IMAGE_FOLDERS[0] / name), bgr, options):
        raise OSError(f"{out / IMAGE_FOLDERS[0] / name}: could not write the image")
    for factor, folder in zip(DOWNSCALES, IMAGE_FOLDERS[1:]):
        # nerfstudio scales the intrinsics by 1 / F for images_F/.
        small = cv2.resize(bgr, (size[0] // factor, size[1] // factor), interpolation=cv2.INTER_AREA)
        if not cv2.imwrite(str(out / folder / name), small, options):
            raise OSError(f"{out / folder / name}: could not write the image")
    return size


class FrameImageWriter:
    """Writes the image files of a stream's frames at `positions` into a dataset folder on a background thread while
    the frames are tracked: at the end only the poses (and what is left) remain to be written. It reads its own copy
    of the stream; a frame it cannot read or write is left to the end's writing, which reports it."""

    def __init__(self, out: Path, stream, positions: Iterable[int]):
        self.out = Path(out)
        self._stream, self._positions = stream.select(), list(positions)
        self.suffix = image_suffix(stream)
        self._written: dict[int, tuple[int, int]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nerfvo-dataset-images", daemon=True)

    def start(self) -> "FrameImageWriter":
        for folder in IMAGE_FOLDERS:
            (self.out / folder).mkdir(parents=True, exist_ok=True)
        self._thread.start()
        return self

    def wait(self, timeout: Optional[float] = None) -> bool:
        """Waits up to `timeout` seconds for the writing to end (every frame, or one it could not write); True if it
        has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def stop(self) -> dict[int, tuple[int, int]]:
        """Stops after the frame in hand; returns the (width, height) of each position written so far."""
        self._stop.set()
        if self._thread.ident is not None:  # (started)
            self._thread.join()
        return dict(self._written)

    def _run(self) -> None:
        for position in self._positions:
            if self._stop.is_set():
                return
            try:  # (`image`, not `image_or_skip`: the tracker's process already reports a frame it skips)
                self._written[position] = write_frame_images(self.out, position, self._stream.image(position),
                                                             self.suffix, copyable_source(self._stream, position))
            except Exception as err:  # noqa: BLE001 - the end's writing meets it again and reports it
                LOGGER.debug("frame %d: its images are left to the end (%s)", position, err)
                return
