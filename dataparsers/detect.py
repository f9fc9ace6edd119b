"""Format detection: `--data PATH` alone picks the right reader from the folder's contents."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Literal, Optional

from dataparsers.readers.replica import looks_like_replica, read_replica
from dataparsers.stream import DataError, FrameStream

Format = Literal["auto", "replica"]

READERS: dict[str, tuple[Callable[[Path], bool], Callable[..., FrameStream]]] = {
    "replica": (looks_like_replica, read_replica),
}
"""Each layout: (does this folder look like it, read it). Detection tries them in this order."""


def detect_format(path: Path) -> str:
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    for name, (looks_like, _) in READERS.items():
        if looks_like(path):
            return name
    raise DataError(f"{path}: no recognisable sequence layout (tried {', '.join(READERS)})")


def open_stream(
    path: Path,
    format: str = "auto",
    start: int = 0,
    end: Optional[int] = None,
    stride: int = 1,
    resize: Optional[tuple[int, int]] = None,
) -> FrameStream:
    """Opens a sequence of any supported layout and applies start/end/stride and resize."""
    path = Path(path)
    name = detect_format(path) if format == "auto" else format
    if name not in READERS:
        raise DataError(f"{path}: unknown format {name!r} (known: {', '.join(READERS)})")
    if not path.exists():
        raise DataError(f"{path}: no such file or folder")
    stream = READERS[name][1](path)
    stream = stream.select(start, end, stride)
    if len(stream) == 0:
        raise DataError(f"{path}: no frames left after start={start} end={end} stride={stride}")
    if resize is not None:
        stream = stream.resized(*resize)
    return stream
