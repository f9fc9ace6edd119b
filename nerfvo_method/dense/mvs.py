"""Plane-sweep multi-view stereo between a keyframe and its neighbouring keyframes, at the tracker's scale.

Fronto-parallel planes uniform in inverse depth over the range of the patch depths; ZNCC over a small window,
averaged over the views that see the pixel; winner-take-all with parabolic sub-plane refinement; confidence from the
matching score, cost uniqueness and image texture. The cost volume comes from a C++ kernel (`plane_sweep.cpp`) where
it builds, else from OpenCV and numpy (`cost_volume_reference`, its definition); so do each pixel's winning plane
and the costs the refinement and the uniqueness test read (`winners`, `winners_reference`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Optional

import cv2
import numpy as np

from native.extension import CppExtension

DISABLE_ENV = "NERFVO_PLANE_SWEEP"
"""Set to `torch` to build the cost volume with OpenCV and numpy (`cost_volume_reference`) instead of the C++ kernel."""
EXTENSION = CppExtension(name="nerfvo_plane_sweep", source=Path(__file__).with_name("plane_sweep.cpp"),
                         what="C++ plane-sweep kernel", disable_env=DISABLE_ENV,
                         flags=("-fno-math-errno",))


def load_plane_sweep(verbose: bool = False) -> Optional[ModuleType]:
    """The compiled cost-volume kernel (`plane_sweep.cpp`), or None where it cannot build."""
    return EXTENSION.load(verbose)


@dataclass(frozen=True)
class MVSConfig:
    max_side: int = 640
    """Longest image side (pixels) the stereo runs at: larger keyframes are matched at an integer fraction of their
    size and their prior brought back to it (each pixel its stereo pixel's value)."""
    planes: int = 48
    """Depth hypotheses (uniform in inverse depth)."""
    window: int = 9
    """ZNCC window side in pixels (at the stereo's size)."""
    min_zncc: float = 0.3
    """Pixels whose best matching score is below this are not confident."""
    uniqueness: float = 0.005
    """The best cost must beat the best non-adjacent hypothesis by at least this."""
    min_texture: float = 0.5
    """Grey-level standard deviation in the window below which a pixel is textureless (not confident)."""
    range_margin: float = 1.5
    """The depth range is the trimmed patch depths' [min / margin, max * margin]."""
    normal_sigma: float = 8.0
    """Gaussian sigma (pixels at the stereo's size) of the robust smoothing of the stereo inverse depth that the normals are taken from."""
    normal_max_residual: float = 0.05
    """A normal is confident where its neighbourhood's RMS relative depth residual to the smoothed surface is below
    this (planar, consistent matches)."""


def _box(x: np.ndarray, k: int) -> np.ndarray:
    return cv2.boxFilter(x, -1, (k, k), normalize=True, borderType=cv2.BORDER_REFLECT)


def window_moments(image: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) grey -> the mean and standard deviation (H, W) of its k x k windows (`_box`'s border)."""
    mu = _box(image, k)
    return mu, np.sqrt(np.maximum(_box(image * image, k) - mu * mu, 0))


def plane_homographies(K: np.ndarray, ref_from_src: list[np.ndarray], inv_depths: np.ndarray) -> np.ndarray:
    """(P, S, 3, 3): for each plane z = 1 / inv_depths[p] of the reference camera and each source, the homography
    from reference pixels to source pixels, K (R + t e3^T inv_d) K^-1 with (R, t) the source-from-reference motion."""
    K_inv = np.linalg.inv(K)
    rotation, translation = [], []
    for T in ref_from_src:
        src_from_ref = np.linalg.inv(T)
        R, t = src_from_ref[:3, :3], src_from_ref[:3, 3:4]
        rotation.append(K @ R @ K_inv)
        translation.append(K @ t @ np.array([[0.0, 0.0, 1.0]]) @ K_inv)
    return np.asarray(rotation)[None] + np.asarray(inv_depths)[:, None, None, None] * np.asarray(translation)[None]


def cost_volume_reference(reference: np.ndarray, sources: list[np.ndarray], homographies: np.ndarray,
                          window: int) -> np.ndarray:
    """(P, H, W) float32 mean (1 - ZNCC) over the sources valid in the whole window (2 where none is), from OpenCV's
    warps and box filters: the definition the C++ kernel is tested against."""
    h, w = reference.shape
    k = window
    mu_r, std_r = window_moments(reference, k)
    cost = np.full((len(homographies), h, w), 2.0, np.float32)
    for p, per_source in enumerate(homographies):
        total = np.zeros((h, w), np.float32)
        count = np.zeros((h, w), np.float32)
        for src, H in zip(sources, per_source):
            warped = cv2.warpPerspective(src, H, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
            valid = cv2.warpPerspective(np.ones_like(src), H, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
            mu_s = _box(warped, k)
            var_s = np.maximum(_box(warped * warped, k) - mu_s * mu_s, 0)
            cov = _box(reference * warped, k) - mu_r * mu_s
            zncc = cov / np.maximum(std_r * np.sqrt(var_s), 1e-6)
            inside = _box(valid, k) > 0.999
            total += np.where(inside, 1.0 - zncc, 0.0)
            count += inside
        cost[p] = np.where(count > 0, total / np.maximum(count, 1), 2.0)
    return cost


def cost_volume(reference: np.ndarray, sources: list[np.ndarray], homographies: np.ndarray, window: int,
                threads: Optional[int] = None) -> np.ndarray:
    """`cost_volume_reference`'s (P, H, W) cost volume from the C++ kernel over `threads` threads (None: as many as
    OpenCV's calls use), or from the reference where the kernel did not build."""
    kernel = load_plane_sweep()
    if kernel is None or min(reference.shape) <= window // 2:  # (the kernel reflects a border once, OpenCV more)
        return cost_volume_reference(reference, sources, homographies, window)
    import torch

    as32 = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    return kernel.cost_volume(as32(reference), as32(np.stack(sources)),
                              torch.from_numpy(np.ascontiguousarray(homographies, dtype=np.float64)), int(window),
                              cv2.getNumThreads() if threads is None else int(threads)).numpy()


APART = 2
"""The uniqueness test's second-best cost is the least over planes more than this many planes from the best."""


def winners_reference(cost: np.ndarray, apart: int = APART) -> tuple[np.ndarray, ...]:
    """(P, H, W) cost -> per pixel (H, W): best (argmin over planes, the first on a tie), its cost, the costs of the
    planes below and above it (clipped to [0, P - 1]) and the least cost over planes more than `apart` from best
    (2 where there is none lower): numpy's definition of the kernel's `winners`."""
    planes, h, w = cost.shape
    best = np.argmin(cost, 0)
    rows, cols = np.mgrid[0:h, 0:w]
    c0 = cost[best, rows, cols]
    lower = cost[np.clip(best - 1, 0, planes - 1), rows, cols]
    higher = cost[np.clip(best + 1, 0, planes - 1), rows, cols]
    masked = cost.copy()
    for d in range(-apart, apart + 1):
        masked[np.clip(best + d, 0, planes - 1), rows, cols] = 2.0
    return best, c0, lower, higher, masked.min(0)


def winners(cost: np.ndarray, apart: int = APART, threads: int = 1) -> tuple[np.ndarray, ...]:
    """`winners_reference` from the C++ kernel over `threads` threads, or from the reference where the kernel did not
    build. One pass over memory: one thread was as fast as two (48 x 240 x 320: 4 and 6 ms, numpy 32 ms)."""
    kernel = load_plane_sweep()
    if kernel is None:
        return winners_reference(cost, apart)
    import torch

    out = kernel.winners(torch.from_numpy(np.ascontiguousarray(cost, np.float32)), int(apart), int(threads))
    return tuple(t.numpy() for t in out)


def plane_sweep(reference: np.ndarray, sources: list[np.ndarray], K: np.ndarray, ref_from_src: list[np.ndarray],
                depth_range: tuple[float, float], config: MVSConfig = MVSConfig(), reference_cost: bool = False):
    """reference: (H, W) float32 grey; sources: grey images; K (3, 3); ref_from_src: (4, 4) each. `reference_cost`:
    the cost volume and the winners from `cost_volume_reference` and `winners_reference` rather than the kernel.

    Returns depth (H, W) float32 (0 where not confident) and confidence (H, W) bool."""
    k = config.window
    std_r = window_moments(reference, k)[1]
    inv_depths = np.linspace(1.0 / depth_range[1], 1.0 / depth_range[0], config.planes)
    homographies = plane_homographies(K, ref_from_src, inv_depths)
    cost = (cost_volume_reference if reference_cost else cost_volume)(reference, sources, homographies, k)
    # the best plane, the costs beside it, and the best hypothesis outside its neighbourhood (uniqueness)
    best, c0, cl, ch, second = (winners_reference if reference_cost else winners)(cost)
    # Sub-plane refinement: a parabola through the best cost and its neighbours (in inverse depth).
    denom = cl - 2 * c0 + ch
    offset = np.where((best > 0) & (best < config.planes - 1) & (denom > 1e-6), 0.5 * (cl - ch) / np.maximum(denom, 1e-6), 0.0)
    step = inv_depths[1] - inv_depths[0]
    inv = inv_depths[best] + np.clip(offset, -0.5, 0.5) * step
    confident = (
        (1.0 - c0 >= config.min_zncc)
        & (second - c0 >= config.uniqueness)
        & (std_r >= config.min_texture)
        & (best > 0) & (best < config.planes - 1)
    )
    depth = np.where(confident, 1.0 / inv, 0.0).astype(np.float32)
    return depth, confident
