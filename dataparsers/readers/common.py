"""Helpers the readers share."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from dataparsers.stream import DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, with a clear error for a missing or corrupt one."""
    if not path.is_file():
        raise DataError(f"{path}: image listed but missing")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DataError(f"{path}: unreadable or corrupt image")
    return image.shape[1], image.shape[0]


def read_table(path: Path, columns: int, what: str) -> list[list[str]]:
    """Rows of a whitespace-separated text index, '#' comments skipped; each row must have `columns` fields."""
    if not path.is_file():
        raise DataError(f"{path}: file missing ({what})")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a text file ({what})") from None
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        if len(fields) < columns:
            raise DataError(f"{path} line {number}: expected {columns} fields, found {len(fields)} ({what})")
        rows.append(fields[:columns])
    return rows


def parse_floats(fields: Iterable[str], source: str) -> list[float]:
    try:
        return [float(x) for x in fields]
    except ValueError as err:
        raise DataError(f"{source}: not a number ({err})") from None


def images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def nearest_stamps(stamps: np.ndarray, queries: np.ndarray, tolerance: float) -> np.ndarray:
    """(Q,) for each query time, the index of the nearest of the sorted `stamps` (the earlier one on a tie), or -1
    where none is within `tolerance` seconds."""
    queries = np.asarray(queries, np.float64)
    if len(stamps) == 0:
        return np.full(len(queries), -1, np.int64)
    right = np.clip(np.searchsorted(stamps, queries), 0, len(stamps) - 1)
    left = np.maximum(right - 1, 0)
    nearest = np.where(np.abs(stamps[left] - queries) <= np.abs(stamps[right] - queries), left, right)
    return np.where(np.abs(stamps[nearest] - queries) <= tolerance, nearest, -1)
