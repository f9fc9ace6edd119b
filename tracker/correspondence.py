"""Correspondence operators: for each edge (a patch of frame i seen in frame j), a 2-D correction of the patch
centre's current reprojection and a 2-D confidence weight, as DPVO's update operator predicts them.

`KLTOperator` is the classical default; a learned operator implements the same `CorrespondenceOperator` protocol.
Both see all of a frame's new edges at once, grouped in pairs of frames, as DPVO's operator sees its whole graph."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence

import cv2
import numpy as np

from tracker.brightness import apply_brightness, brightness_change, fit_brightness, sample_nearest, window_statistics
from tracker.lucas_kanade import frame_pyramid, load_lucas_kanade, pyramid_levels, track_pairs


@dataclass
class FrameImage:
    """What an operator may keep per frame: here the grey image that Lucas-Kanade and patch selection see."""

    grey: np.ndarray
    """(H, W) uint8"""
    statistics: Optional[np.ndarray] = None
    """(2, H, W) float32 mean grey level and its standard deviation around each pixel
    (`KLTOperator.brightness_window`), or None"""
    pyramid: Optional[np.ndarray] = None
    """(3, total) float32 the grey image's pyramid with its gradients (`lucas_kanade.frame_pyramid`), or None"""
    levels: int = 0
    """Levels above the base that `pyramid` holds."""


def blur_reference(image: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W) float32 -> (H, W) float32: OpenCV's Gaussian blur at full resolution (reflected border)."""
    return cv2.GaussianBlur(image, (0, 0), sigma)


def wide_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W) float32 -> (H, W) float32: `blur_reference`, computed at half resolution for sigma >= 8 (the blur of a
    wide kernel has no detail a half-size grid loses): area-halved, blurred by sigma / 2, bilinearly enlarged. At
    320x240 and sigma 16: 0.23 against 1.75 ms, on a 7-Scenes frame within 2.3 grey levels of the reference (0.11 on
    average)."""
    h, w = image.shape
    if sigma < 8 or h < 16 or w < 16:
        return blur_reference(image, sigma)
    half = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    return cv2.resize(cv2.GaussianBlur(half, (0, 0), sigma / 2), (w, h), interpolation=cv2.INTER_LINEAR)


def high_pass(grey: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W) uint8 -> (H, W) uint8: the image minus its Gaussian blur of `sigma` pixels (`wide_blur`), around 128
    (clipped). It removes what varies slowly across the image and between frames of a real camera (auto-exposure,
    vignetting, lighting) and keeps the texture that Lucas-Kanade matches."""
    g = grey.astype(np.float32)
    return np.clip(g - wide_blur(g, sigma) + 128.0, 0, 255).astype(np.uint8)


class CorrespondenceOperator(Protocol):
    def prepare(self, image_rgb: np.ndarray) -> FrameImage:
        """Per-frame work done once (features, pyramids)."""

    def correct(self, sources: Sequence[FrameImage], targets: Sequence[FrameImage], uv_source: np.ndarray,
                uv_reprojected: np.ndarray, guided: bool = False, visible: Optional[np.ndarray] = None,
                warp: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """P pairs of frames (sources[p] -> targets[p]); uv_source (P, M, 2) the patch centres in each source frame,
        uv_reprojected (P, M, 2) their current reprojections in its target frame -> (delta (P, M, 2), weight
        (P, M, 2)): the correspondence is uv_reprojected + delta. `guided`: the reprojections were already corrected
        by the target's own matches (the tracker's guided measurement), so an operator may search nearer to them.
        `visible` (P, M): False for a patch that lies behind the target camera, which gets weight 0 (None: every
        patch is in front). `warp` (P, M, 2, 2): d(uv_target) / d(uv_source) at each patch under the current poses
        and inverse depths (how its neighbourhood is predicted to scale and turn), given only to an operator whose
        `warps_windows` attribute is true."""


MAX_WARP = 2.0
"""A patch's window is warped where its predicted change of scale lies within 1 / MAX_WARP and MAX_WARP in every
direction; elsewhere it is translated (such a patch rarely passes the check either way)."""


MIN_WARP_PX = 0.25
"""A warp that moves no corner of the window by more than this (pixels) is not applied: the window is translated
(exactly as without warps, and without the cost of sampling it warped)."""


def template_warps(jacobian: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """d(uv_target) / d(uv_source) (P, M, 2, 2) -> the kernel's warps (P, M, 2, 2) for the forward track (template in
    the source frame: its inverse) and the backward check (template in the target frame: itself); the identity where
    it is not finite, changes scale beyond `MAX_WARP` in any direction or moves the corners of a `window`-pixel window
    by less than `MIN_WARP_PX`."""
    finite = np.isfinite(jacobian).all((-1, -2))
    J = np.where(finite[..., None, None], jacobian, np.eye(2))
    a, b, c, d = J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1]
    det = a * d - b * c
    # the singular values of a 2x2 matrix in closed form: s1^2 + s2^2 = |J|_F^2, s1 s2 = |det|
    frobenius = a * a + b * b + c * c + d * d
    root = np.sqrt(np.maximum(frobenius * frobenius - 4.0 * det * det, 0.0))
    largest, smallest = np.sqrt((frobenius + root) / 2), np.sqrt(np.maximum(frobenius - root, 0.0) / 2)
    half = (window - 1) / 2  # the largest move of a corner (+-half, +-half) along either axis
    moved = half * np.maximum(np.abs(a - 1) + np.abs(b), np.abs(c) + np.abs(d - 1))
    use = finite & (largest <= MAX_WARP) & (smallest >= 1.0 / MAX_WARP) & (moved >= MIN_WARP_PX)
    backward = np.where(use[..., None, None], J, np.eye(2))
    det = np.where(use, det, 1.0)
    forward = np.stack([np.stack([d, -b], -1), np.stack([-c, a], -1)], -2) / det[..., None, None]
    return np.where(use[..., None, None], forward, np.eye(2)), backward


def _within(uv: np.ndarray, w: int, h: int, margin: float = 0.0) -> np.ndarray:
    """(...,) whether each (..., 2) point lies inside a w x h image grown by `margin` pixels on every side (NaN: no)."""
    return (uv[..., 0] >= -margin) & (uv[..., 0] <= w - 1 + margin) & (uv[..., 1] >= -margin) & (uv[..., 1] <= h - 1 + margin)


@dataclass
class KLTOperator:
    """Pyramidal Lucas-Kanade (OpenCV) started at the current reprojection, with a forward-backward check.

    Confidence: zero where LK fails, leaves the image or the forward-backward error exceeds the bound; otherwise
    exp(-(fb / bound)^2) times a photometric term exp(-err / 20), err the mean absolute window difference."""

    window: int = 15
    levels: int = 3
    forward_backward_px: float = 1.0
    outside_margin: float = 30.0
    """Lucas-Kanade is not run for a patch whose start lies farther than this (pixels) outside the target image
    (such starts practically never come back inside with a passing check)."""
    backward_levels: int = 0
    """Pyramid levels above the base image for the backward check, which starts at the patch centre itself (each
    OpenCV call builds its pyramids anew, so 0 is about a quarter faster)."""
    guided_levels: Optional[int] = None
    """Pyramid levels above the base image for the forward tracks of a `guided` call (None: `levels`)."""
    smooth_sigma: float = 1.0
    """> 0: Lucas-Kanade and patch selection see each grey frame blurred by a Gaussian of this many pixels; the
    brightness fit's window statistics are taken before it (docs/decisions.md)."""
    highpass_sigma: float = 0.0
    """> 0: Lucas-Kanade and patch selection see `high_pass(grey, sigma)` instead of the grey image (see there)."""
    brightness: bool = True
    """Bring each pair's source frame to its target's exposure before Lucas-Kanade: a gain and an offset per pair
    of frames (`tracker.brightness`)."""
    brightness_window: int = 31
    """Side of the windows whose grey-level mean and spread the brightness fit compares (pixels; wider than the
    Lucas-Kanade window, so that a few pixels of reprojection error barely change them)."""
    brightness_min_change: float = 2.0
    """A fitted brightness change under this (grey levels, the mean change over the grey range) is not applied."""
    native: bool = True
    """Lucas-Kanade in the C++ kernel over pyramids built once per frame (`tracker.lucas_kanade`) where it builds;
    False: OpenCV's calls, which build both frames' pyramids each time."""
    warp: bool = True
    """With the kernel: each template window warped by the patch's predicted change of scale and turn (`correct`'s
    `warp`), within `MAX_WARP`; False (and with OpenCV's calls): translated windows."""

    @property
    def warps_windows(self) -> bool:
        """True where `correct` uses the `warp` it is given: `warp` set and the kernel built (OpenCV's calls track
        translated windows, so the measurement need not compute the Jacobians for them)."""
        return self.warp and self.native and load_lucas_kanade() is not None

    def prepare(self, image_rgb: np.ndarray) -> FrameImage:
        grey = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
        if self.highpass_sigma > 0:
            grey = high_pass(grey, self.highpass_sigma)
        statistics = window_statistics(grey, self.brightness_window) if self.brightness else None
        if self.smooth_sigma > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), self.smooth_sigma)
        frame = FrameImage(grey=grey, statistics=statistics)
        if self.native and load_lucas_kanade() is not None:
            wanted = max(self.levels, self.backward_levels, self.guided_levels or 0)
            frame.levels = pyramid_levels(*grey.shape, self.window, wanted)
            frame.pyramid = frame_pyramid(grey, frame.levels, self.window)
        return frame

    def _exposure_change(self, sources: Sequence[FrameImage], targets: Sequence[FrameImage], uv: np.ndarray,
                         guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(gain, offset) (P,) that bring each pair's source frame to its target's exposure: fitted at the patch
        centres uv (P, M, 2) and at their reprojections guess (P, M, 2), the identity where they would change the
        grey levels by less than `brightness_min_change`."""
        P = len(sources)
        if not self.brightness or any(f.statistics is None for f in (*sources, *targets)):
            return np.ones(P), np.zeros(P)
        at_source = sample_nearest([f.statistics for f in sources], uv)
        at_target = sample_nearest([f.statistics for f in targets], guess)
        gain, offset = fit_brightness(at_source, at_target)
        change = brightness_change(gain, offset) >= self.brightness_min_change
        return np.where(change, gain, 1.0), np.where(change, offset, 0.0)

    def _lk(self, a: FrameImage, b: FrameImage, pts: np.ndarray, guess: np.ndarray, levels: Optional[int] = None):
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
        out, status, err = cv2.calcOpticalFlowPyrLK(
            a.grey, b.grey, pts.astype(np.float32).reshape(-1, 1, 2),
            guess.astype(np.float32).reshape(-1, 1, 2).copy(),
            winSize=(self.window, self.window), maxLevel=self.levels if levels is None else levels, criteria=criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        err = err.reshape(-1)  # NaN where OpenCV lost the point: inf, as for a point not tracked
        err = np.where(np.isfinite(err), err, np.inf)
        return out.reshape(-1, 2).astype(np.float64), status.reshape(-1).astype(bool), err

    def _track_pairs(self, sources: Sequence[FrameImage], targets: Sequence[FrameImage], uv: np.ndarray,
                     guess: np.ndarray, gain: np.ndarray, offset: np.ndarray, levels: Optional[int] = None,
                     jacobian: Optional[np.ndarray] = None):
        """P pairs, uv and guess (P, M, 2), each source frame compared at gain * grey + offset (P,): (forward
        (P, M, 2), forward ok (P, M), error (P, M), backward (P, M, 2), backward ok (P, M)), NaN / False / inf where
        Lucas-Kanade was not run: not from a start over `outside_margin` px outside the target image (a patch that
        has left the view), and the backward check not where the forward track failed (those edges get no weight
        anyway). With every frame's pyramid built (`native`): two calls of the C++ kernel; otherwise one OpenCV call
        per pair and direction (about 4 us a point plus 0.1-0.4 ms for both frames' pyramids). `jacobian` (P, M, 2, 2)
        or None: warps the kernel's windows (`template_warps`)."""
        h, w = targets[0].grey.shape
        levels = self.levels if levels is None else levels
        track = _within(guess, w, h, self.outside_margin)
        frames = (*sources, *targets)
        if all(f.pyramid is not None for f in frames):
            kernel = load_lucas_kanade()
            have = min(f.levels for f in frames)
            from_source, from_target = [f.pyramid for f in sources], [f.pyramid for f in targets]
            warp_forward, warp_backward = (None, None) if jacobian is None else template_warps(jacobian, self.window)
            forward, ok, err = track_pairs(kernel, from_source, from_target, (h, w), uv,
                                           np.where(track[..., None], guess, np.nan), gain, offset,
                                           min(levels, have), self.window, warp=warp_forward)
            forward_good = ok & _within(forward, w, h) & np.isfinite(forward).all(-1)
            backward, ok_back, _ = track_pairs(kernel, from_target, from_source, (h, w), forward,
                                               np.where(forward_good[..., None], uv, np.nan), gain, offset,
                                               min(self.backward_levels, have), self.window, of_target=True,
                                               warp=warp_backward)
            return forward, forward_good, err, backward, ok_back
        adjusted = [f if (g, o) == (1.0, 0.0) else FrameImage(grey=apply_brightness(f.grey, g, o))
                    for f, g, o in zip(sources, gain, offset)]
        P, M = uv.shape[:2]
        forward, ok, err = np.full((P, M, 2), np.nan), np.zeros((P, M), bool), np.full((P, M), np.inf)
        for p in range(P):
            i = np.flatnonzero(track[p])
            if len(i):
                forward[p, i], ok[p, i], err[p, i] = self._lk(adjusted[p], targets[p], uv[p, i], guess[p, i], levels)
        forward_good = ok & _within(forward, w, h) & np.isfinite(forward).all(-1)
        backward, ok_back = np.full((P, M, 2), np.nan), np.zeros((P, M), bool)
        for p in range(P):
            i = np.flatnonzero(forward_good[p])
            if len(i):
                backward[p, i], ok_back[p, i], _ = self._lk(targets[p], adjusted[p], forward[p, i], uv[p, i],
                                                            self.backward_levels)
        return forward, forward_good, err, backward, ok_back

    def correct(self, sources, targets, uv_source, uv_reprojected, guided=False, visible=None, warp=None):
        """Lucas-Kanade from the reprojections of the `visible` patches. The brightness fit samples every patch's
        reprojection, the mirrored ones of patches behind the camera included: left out, the tuning half's fast
        street was tracked worse (docs/decisions.md). `warp` (P, M, 2, 2): d(uv_target) / d(uv_source) at each patch
        (`projective.transfer_pairs_with_jacobian`), which warps its window where `self.warp` (None: translated windows)."""
        P, M = uv_source.shape[:2]
        if P * M == 0:
            return np.zeros((P, M, 2)), np.zeros((P, M, 2))
        h, w = targets[0].grey.shape
        guess = np.where(np.isfinite(uv_reprojected), uv_reprojected, uv_source)
        guess = np.clip(guess, -w, 2 * w)
        levels = self.guided_levels if guided else None
        gain, offset = self._exposure_change(sources, targets, uv_source, guess)
        start = guess if visible is None else np.where(visible[..., None], guess, np.nan)  # NaN: not tracked
        forward, forward_good, err, backward, ok_back = self._track_pairs(sources, targets, uv_source, start, gain,
                                                                          offset, levels,
                                                                          warp if self.warp else None)
        fb = np.linalg.norm(backward - uv_source, axis=-1)
        good = forward_good & ok_back & (fb < self.forward_backward_px)
        # (bounded first: LK returns huge or non-finite values for the patches it lost, masked out by `good` anyway)
        fb_bounded = np.minimum(np.nan_to_num(fb, nan=1e3), 1e3)
        err_bounded = np.clip(np.nan_to_num(err, nan=1e3, posinf=1e3), 0.0, 1e3)
        confidence = np.exp(-((fb_bounded / self.forward_backward_px) ** 2)) * np.exp(-err_bounded / 20.0)
        weight = np.where(good, confidence, 0.0)
        delta = np.where(good[..., None], forward - guess, 0.0)
        return delta, np.repeat(weight[..., None], 2, -1)
