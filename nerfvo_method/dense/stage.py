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

from nerfvo_method.dense.priors import Backend, DensePrior, KeyframeView, dense_prior
from tracker.events import KeyframeEvent

LOGGER = logging.getLogger("nerfvo.geometry")


@dataclass
class DenseStageConfig:
    backend: Backend = "mvs"
    alignment: Optional[str] = None
    """None: the backend's default"""
    neighbours: int = 4
    """Keyframes nearest in time that multi-view stereo matches against (of those far enough: `min_baseline`)."""
    min_baseline: float = 0.0
    """> 0: multi-view stereo matches a keyframe only against keyframes whose camera centre lies at least this
    fraction of its median patch depth away (0.02: a triangulation angle of about 1 degree), nearest in time first,
    each also that far from the ones already chosen; the largest baselines where none is that far; a prior computed
    before two keyframes that far have arrived is computed again once they have (`DenseStage.upgrades`). 0 (the
    default): the nearest in time, whatever their baseline. The first keyframes of a sequence are a few frames apart
    (DPVO's initialisation keeps them all) and, matched against each other, get poor priors (the seed-2 room's first
    five 4-11 % off the ground truth at the median, 1-2 % for the next ones; on streamed runs of the seed-0 and
    seed-1 rooms 1-4 % of their pixels confident, against 69-73 % at 0.02). Yet the joint pose optimisation did not
    gain from the better priors: in replay (2000 iterations, training seeds 42 and 7) the seed-1 room's refined ATE was
    0.264 / 0.249 cm at 0.02 against 0.232 / 0.233 at 0 (tracking 0.278), the seed-2 room's 0.300 / 0.305 against
    0.294 / 0.308 (README, dense geometry)."""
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
        self.matched: dict[int, list[int]] = {}
        """The keyframes each computed multi-view stereo prior was matched against."""
        self.provisional: set[int] = set()
        """Keyframes whose prior was computed before `lookahead` newer keyframes lay at `min_baseline` from them."""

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
        pending list. Complete: `lookahead` newer keyframes, whatever their baseline (mapping starts early); a prior
        computed before `lookahead` of them lie at `min_baseline` is provisional (`upgrades`)."""
        known = sorted(self.events)
        out = []
        for k in list(self.pending):
            newer = len(known) - 1 - known.index(k)
            if final or newer >= self.lookahead:
                out.append(k)
                self.pending.remove(k)
        return out

    def upgrades(self, final: bool = False) -> list[int]:
        """Keyframes whose provisional prior should be computed again (`prior`) now that `lookahead` newer keyframes
        lie at `min_baseline` from them (or the stream has ended) and their stereo neighbours have changed."""
        out = []
        for k in sorted(self.provisional):
            if not (final or self._far_newer(k) >= self.lookahead):
                continue
            if self.neighbours(k) != self.matched.get(k):
                out.append(k)
            else:
                self.provisional.discard(k)
        return out

    def _far_newer(self, k: int) -> int:
        newer = [j for j in self.events if j > k]
        return int(np.count_nonzero(self._baselines(k, newer) >= self.config.min_baseline)) if newer else 0

    def _baselines(self, k: int, others: list[int], centre: Optional[np.ndarray] = None) -> np.ndarray:
        """(len(others),) the distance of each keyframe's camera centre from keyframe k's (or from `centre`), over
        k's median patch depth (inf where k has no patch depth: any baseline will do)."""
        depth = self.patch_depth[k]
        depth = depth[np.isfinite(depth) & (depth > 0)]
        centre = self.poses[k][:3, 3] if centre is None else centre
        distance = np.array([np.linalg.norm(self.poses[j][:3, 3] - centre) for j in others])
        return distance / np.median(depth) if len(depth) else np.full(len(others), np.inf)

    def neighbours(self, k: int) -> list[int]:
        """The keyframes multi-view stereo matches keyframe k against: of those at `min_baseline` or farther from it,
        nearest in time first, each also that far from the ones already chosen (views that add a baseline, not the
        same one again), then the others of them; where none is that far, the farthest."""
        others = [j for j in sorted(self.events) if j != k]
        if not others:
            return []
        baseline = self._baselines(k, others)
        far = [j for j, b in zip(others, baseline) if b >= self.config.min_baseline]
        if not far:
            order = np.lexsort((np.abs(np.array(others) - k), -baseline))  # the farthest, then the nearest in time
            return [others[i] for i in order[: self.config.neighbours]]
        far.sort(key=lambda j: abs(j - k))  # stable: the older first on a tie
        chosen: list[int] = []
        for j in far:
            if len(chosen) == self.config.neighbours:
                break
            apart = self._baselines(k, chosen, self.poses[j][:3, 3]) if chosen else np.zeros(0)
            if (apart >= self.config.min_baseline).all():
                chosen.append(j)
        chosen += [j for j in far if j not in chosen][: self.config.neighbours - len(chosen)]
        return chosen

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
        self.provisional.discard(k)
        if self.config.backend == "mvs" and self.config.min_baseline > 0 and self._far_newer(k) < self.lookahead:
            self.provisional.add(k)
        return prior

    def _compute(self, k: int) -> Optional[DensePrior]:
        backend = self.config.backend
        if backend == "none":
            return None
        self.matched[k] = self.neighbours(k)
        neighbours = [self.view(j) for j in self.matched[k]]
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
