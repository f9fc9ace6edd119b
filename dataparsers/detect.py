"""Format detection: `--data PATH` alone picks the right reader from the folder's contents."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Literal, Optional

from dataparsers.readers.images import looks_like_images, read_images
from dataparsers.readers.kitti import looks_like_kitti, read_kitti
from dataparsers.readers.replica import looks_like_replica, read_replica
from dataparsers.readers.scannet import looks_like_scannet, read_scannet
from dataparsers.readers.sevenscenes import looks_like_sevenscenes, read_sevenscenes
from dataparsers.readers.tum import looks_like_tum, read_tum
from dataparsers.stream import DataError, FrameStream

Format = Literal["auto", "replica", "tum", "scannet", "kitti", "7scenes", "images"]

READERS: dict[str, tuple[Callable[[Path], bool], Callable[[Path], FrameStream]]] = {
    "replica": (looks_like_replica, read_replica),
    "tum": (looks_like_tum, read_tum),
    "scannet": (looks_like_scannet, read_scannet),
    "kitti": (looks_like_kitti, read_kitti),
    "7scenes": (looks_like_sevenscenes, read_sevenscenes),
    "images": (looks_like_images, read_images),
}
"""Each layout: (does this path look like it, read it). Detection tries them in this order."""


def detect_format(path: Path) -> str:
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    for name, (looks_like, _) in READERS.items():
        try:
            if looks_like(path):
                return name
        except OSError:
            continue
    raise DataError(f"{path}: no recognisable sequence layout (tried {', '.join(READERS)})")


def open_stream(
    path: Path,
    format: str = "auto",
    start: int = 0,
    end: Optional[int] = None,
    stride: int = 1,
    resize: Optional[tuple[int, int]] = None,
    calibration: Optional[Path] = None,
    fov: Optional[float] = None,
) -> FrameStream:
    """Opens a sequence of any supported layout and applies start/end/stride and resize (`calibration`, `fov`: an
    image folder's or a video's calibration file, or its horizontal field of view in degrees where it has none).

    Raises `DataError` (only) for anything wrong with the data: the message names the file and the problem."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    name = detect_format(path) if format == "auto" else format
    if name not in READERS:
        raise DataError(f"{path}: unknown format {name!r} (known: {', '.join(READERS)})")
    reader = READERS[name][1]
    try:
        stream = read_images(path, calibration, fov) if name == "images" else reader(path)
    except DataError:
        raise
    except (OSError, ValueError, IndexError, KeyError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: cannot read as {name} ({type(err).__name__}: {err})") from None
    stream = stream.select(start, end, stride)
    if len(stream) == 0:
        raise DataError(f"{path}: no frames left after start={start} end={end} stride={stride}")
    if resize is not None:
        stream = stream.resized(*resize)
    return stream
