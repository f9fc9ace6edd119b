"""The dense-geometry stage over a stream of keyframe events: which keyframes are ready, with which neighbours.

Multi-view stereo matches a keyframe against the keyframes nearest to it in time, so a keyframe waits until
`lookahead` newer keyframes have arrived (or the stream has ended); the other backends need nothing but the keyframe
itself. Poses and patch depths are the tracker's latest for every keyframe (the window's updates overwrite them);
a prior already computed is re-aligned in scale when its keyframe's patch depths later move (`rescales`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from nerfvo_method.geometry.priors import Backend, DensePrior, KeyframeView, dense_prior
from tracker.events import KeyframeEvent

LOGGER = logging.getLogger("nerfvo.geometry")


@dataclass
class DenseStageConfig:
    backend: Backend = "mvs"
    alignment: Optional[str] = None
    """None: the backend's default"""
    neighbours: int = 4
    """Keyframes nearest in time that multi-view stereo matches against."""
    realign_tolerance: float = 0.01
    """A computed prior is rescaled when the median ratio of its keyframe's current patch depths to those it was
    aligned to leaves 1 +- this."""


class DenseStage:
    """Collects keyframe events and computes each keyframe's `DensePrior` once its neighbours are known."""

    def __init__(self, config: DenseStageConfig, gt_depth: Optional[Callable[[int], Optional[np.ndarray]]] = None,
                 omnidata: Optional[Callable[[], object]] = None):
        self.config = config
        self._gt_depth = gt_depth
        self._omnidata_factory = omnidata
        self._omnidata = None
        self.events: dict[int, KeyframeEvent] = {}
        self.poses: dict[int, np.ndarray] = {}
        self.patch_depth: dict[int, np.ndarray] = {}
        """The tracker's latest patch depths of each keyframe."""
        self.aligned_to: dict[int, np.ndarray] = {}
        """The patch depths each computed prior stands on (those it was computed with, or last rescaled to)."""
        self.pending: list[int] = []

    @property
    def lookahead(self) -> int:
        return self.config.neighbours // 2 if self.config.backend == "mvs" else 0

    def add(self, event: KeyframeEvent) -> None:
        self.events[event.frame_index] = event
        for index, pose in zip(event.window_frame_indices, event.window_world_from_cam):
            self.poses[int(index)] = pose
        self.patch_depth[event.frame_index] = event.patch_depth
        if event.window_patch_depth is not None:
            for index, depth in zip(event.window_frame_indices, event.window_patch_depth):
                self.patch_depth[int(index)] = depth
        self.pending.append(event.frame_index)
        self.pending.sort()

    def ready(self, final: bool = False) -> list[int]:
        """Pending keyframes whose neighbours are complete (all of them when `final`), oldest first; they leave the
        pending list."""
        known = sorted(self.events)
        out = []
        for k in list(self.pending):
            newer = len(known) - 1 - known.index(k)
            if final or newer >= self.lookahead:
                out.append(k)
                self.pending.remove(k)
        return out

    def view(self, k: int) -> KeyframeView:
        e = self.events[k]
        return KeyframeView(e.image, e.intrinsics, self.poses[k], e.patch_uv, self.patch_depth[k])

    def rescales(self, frame_indices) -> list[tuple[int, float, np.ndarray]]:
        """(keyframe, factor, its current patch depths) for each of these keyframes whose computed prior no longer
        fits its patch depths: the factor (the median ratio of current to aligned-to patch depths) takes the prior's
        depth to the tracker's current scale there. The prior's new footing is recorded."""
        out = []
        tolerance = np.log1p(self.config.realign_tolerance)
        for k in map(int, frame_indices):
            if k not in self.aligned_to:
                continue
            now, then = self.patch_depth[k], self.aligned_to[k]
            valid = np.isfinite(now) & np.isfinite(then) & (now > 0) & (then > 0)
            if not valid.any():
                continue
            log_ratio = float(np.median(np.log(now[valid] / then[valid])))
            if abs(log_ratio) > tolerance:
                self.aligned_to[k] = now
                out.append((k, float(np.exp(log_ratio)), now))
        return out

    def prior(self, k: int) -> Optional[DensePrior]:
        """The prior of keyframe k (None for the 'none' backend); a backend that cannot run for this keyframe (no
        neighbours, no usable patches) falls back to the patch depths alone, or to no prior where no patch has a
        depth, with a logged reason."""
        prior = self._compute(k)
        if prior is not None:
            self.aligned_to[k] = self.patch_depth[k]
        return prior

    def _compute(self, k: int) -> Optional[DensePrior]:
        backend = self.config.backend
        if backend == "none":
            return None
        known = np.array(sorted(self.events), np.int64)
        order = np.argsort(np.abs(known - k), kind="stable")
        neighbours = [self.view(int(j)) for j in known[order] if j != k][: self.config.neighbours]
        gt_depth = None
        if backend == "ground-truth":
            gt_depth = self._gt_depth(k) if self._gt_depth is not None else None
            if gt_depth is None:
                raise ValueError(f"frame {k}: no ground-truth depth for the 'ground-truth' prior")
        omnidata = None
        if backend == "omnidata":
            if self._omnidata is None and self._omnidata_factory is not None:
                self._omnidata = self._omnidata_factory()  # loaded once, when the first prior is computed
            omnidata = self._omnidata
        view = self.view(k)
        has_depth = (np.isfinite(view.patch_depth) & (view.patch_depth > 0)).any()
        if backend in ("mvs", "omnidata", "sparse") and not has_depth:
            LOGGER.warning("keyframe %d: no patch has a depth to align to; no %s prior", k, backend)
            return None
        if backend == "mvs" and not neighbours:
            LOGGER.warning("keyframe %d: no neighbouring keyframe for stereo; using the patch depths alone", k)
            return dense_prior("sparse", view, [])
        try:
            return dense_prior(backend, view, neighbours, gt_depth=gt_depth, alignment=self.config.alignment,
                               omnidata=omnidata)
        except ValueError as err:
            if backend == "ground-truth":
                raise
            LOGGER.warning("keyframe %d: %s prior failed (%s); using the patch depths alone", k, backend, err)
            return dense_prior("sparse", view, [])
