"""Pyramidal Lucas-Kanade over pyramids built once per frame (`lucas_kanade.cpp`): OpenCV's iteration without its
per-call pyramid building, which is most of a call's time at the tracker's 96 points (0.36 of 0.6 ms at 320x240).
`None` from `load_lucas_kanade()` where the C++ extension cannot build; the operator then calls OpenCV."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import Optional, Sequence

import cv2
import numpy as np

from native.extension import CppExtension

DISABLE_ENV = "NERFVO_LUCAS_KANADE"
"""Set to `torch` to use OpenCV's calls instead of the C++ kernel."""
EXTENSION = CppExtension(name="nerfvo_lucas_kanade", source=Path(__file__).with_name("lucas_kanade.cpp"),
                         what="C++ Lucas-Kanade kernel", disable_env=DISABLE_ENV,
                         flags=("-fopenmp-simd",))
MIN_EIGEN = 1e-4
"""OpenCV's default `minEigThreshold` (its units: the smaller eigenvalue of the window's gradient matrix over its
pixel count, the gradients in 1/32 grey levels a pixel, over 2^20)."""


def load_lucas_kanade(verbose: bool = False) -> Optional[ModuleType]:
    return EXTENSION.load(verbose)


def pyramid_levels(height: int, width: int, window: int, levels: int) -> int:
    """The levels above the base a `levels`-level pyramid of a height x width frame has, as OpenCV builds it: none
    whose side is not larger than the window."""
    have = 0
    while have < levels:
        width, height = (width + 1) // 2, (height + 1) // 2
        if width <= window or height <= window:
            break
        have += 1
    return have


def border(window: int) -> int:
    """The border (pixels) around each pyramid level that `lucas_kanade.cpp` reads for a window of this side."""
    return (window + 7) // 8 * 8 + 1


def frame_pyramid(grey: np.ndarray, levels: int, window: int) -> np.ndarray:
    """(H, W) uint8 -> (3, total) float32: per level (cv2.pyrDown of the last) its grey levels and their Scharr
    derivatives d/dx, d/dy in grey levels a pixel, each grown by `border(window)` pixels as OpenCV's Lucas-Kanade
    grows them (the grey levels reflected, the derivatives zero), the levels one after another (the layout
    `lucas_kanade.cpp` reads)."""
    pad, sizes, (h, w) = border(window), [], grey.shape
    for _ in range(levels + 1):
        sizes.append((h, w))
        h, w = (h + 1) // 2, (w + 1) // 2
    out = np.zeros((3, sum((h + 2 * pad) * (w + 2 * pad) for h, w in sizes)), np.float32)
    level, start = grey, 0
    for i, (h, w) in enumerate(sizes):
        if i:
            level = cv2.pyrDown(level)
        size = (h + 2 * pad) * (w + 2 * pad)
        image, dx, dy = (out[c, start : start + size].reshape(h + 2 * pad, w + 2 * pad) for c in range(3))
        np.copyto(image, cv2.copyMakeBorder(level, pad, pad, pad, pad, cv2.BORDER_REFLECT_101), casting="unsafe")
        dx[pad:-pad, pad:-pad] = cv2.Scharr(level, cv2.CV_32F, 1, 0, scale=1.0 / 32.0)
        dy[pad:-pad, pad:-pad] = cv2.Scharr(level, cv2.CV_32F, 0, 1, scale=1.0 / 32.0)
        start += size
    return out


def track_pairs(kernel: ModuleType, sources: Sequence[np.ndarray], targets: Sequence[np.ndarray], shape: tuple[int, int],
                points: np.ndarray, start: np.ndarray, gain: np.ndarray, offset: np.ndarray, levels: int,
                window: int, of_target: bool = False, iterations: int = 20, epsilon: float = 0.03,
                threads: Optional[int] = None, warp: Optional[np.ndarray] = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P pairs of `frame_pyramid`s (template sources[p], searched targets[p]) of frames of `shape` (H, W), points and
    start (P, M, 2) in pixels (start NaN: not tracked), the template (`of_target`: the searched frame) compared at
    gain[p] * grey + offset[p], saturated to [0, 255] as an 8-bit frame would be ->
    (end (P, M, 2) float64, ok (P, M), error (P, M): the mean absolute window difference at the end, inf where not
    ok), OpenCV's criteria: at most `iterations` steps a level, or a step under `epsilon` pixels; the points spread
    over `threads` threads (None: as many as OpenCV's calls use, `cv2.getNumThreads()`). `warp` (P, M, 2, 2): the
    template frame's window offset for each offset in the searched frame (the template window sampled under it, its
    gradients carried along); None: the identity, a translated window as OpenCV's."""
    import torch

    as32 = lambda x: torch.from_numpy(np.ascontiguousarray(x, np.float32))  # noqa: E731
    end, ok, error = kernel.track_pairs([torch.from_numpy(s) for s in sources], [torch.from_numpy(t) for t in targets],
                                        int(shape[0]), int(shape[1]), border(window), as32(points), as32(start), as32(gain),
                                        as32(offset), torch.empty(0) if warp is None else as32(warp),
                                        bool(of_target), int(levels), int(window), int(iterations), float(epsilon),
                                        MIN_EIGEN, cv2.getNumThreads() if threads is None else int(threads))
    return end.numpy().astype(np.float64), ok.numpy(), error.numpy().astype(np.float64)
