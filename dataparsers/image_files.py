"""Decoding an image file strictly: OpenCV decodes a truncated JPEG or PNG into a partial image without a word, so
the file's end marker is checked first (JPEG's EOI after its last scan, PNG's IEND chunk)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import cv2
import numpy as np

JPEG_START, JPEG_SCAN, JPEG_END = b"\xff\xd8", b"\xff\xda", b"\xff\xd9"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def truncation(data: bytes) -> Optional[str]:
    """Why the encoded image `data` is incomplete (a JPEG without an end marker after its last scan, a PNG without
    its IEND chunk), or None where it is complete or of another format."""
    if data.startswith(JPEG_START):
        scan = data.rfind(JPEG_SCAN)
        if scan < 0:
            return "a truncated JPEG (no start-of-scan marker: no image data)"
        if data.rfind(JPEG_END) < scan:  # entropy-coded data cannot hold the marker: it is the real end
            return "a truncated JPEG (no end-of-image marker after its image data)"
    elif data.startswith(PNG_SIGNATURE):
        end = data.rfind(b"IEND")
        if end < 0 or len(data) < end + 8:  # the chunk type, then its 4-byte CRC
            return "a truncated PNG (no IEND chunk)"
    return None


def read_image(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """The image at `path` decoded by OpenCV; ValueError (with the reason) where it is empty, truncated or cannot be
    decoded."""
    data = Path(path).read_bytes()
    if not data:
        raise ValueError("empty file")
    reason = truncation(data)
    if reason is not None:
        raise ValueError(reason)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise ValueError("unreadable or corrupt image")
    return image
