"""The dense-geometry stage over a stream of keyframe events: which keyframes are ready, with which neighbours.

Multi-view stereo matches a keyframe against the keyframes nearest to it in time, so a keyframe waits until
`lookahead` newer keyframes have arrived (or the stream has ended); the other backends need nothing but the keyframe
itself. Poses and patch depths are the tracker's latest for every keyframe (the window's updates overwrite them);
a prior already computed is re-aligned in scale when its keyframe's patch depths later move (`rescales`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from dataparsers.stream import DataError, FrameStream
from nerfvo_method.dense.alignment import Alignment
from nerfvo_method.dense.backend import Checkpoints, PriorInputs
from nerfvo_method.dense.backends.sparse import BACKEND as SPARSE
from nerfvo_method.dense.priors import DensePrior
from nerfvo_method.dense.registry import BackendChoice, backend
from tracker.events import KeyframeEvent
from tracker.keyframe import NO_IMAGE, Keyframe

LOGGER = logging.getLogger("nerfvo.geometry")
IMAGES_KEPT = 8
"""Keyframe images the stage holds beyond those of the keyframes waiting for their prior (`forget_images`): stereo
matches mostly against the keyframes nearest in time."""


@dataclass
class DenseStageConfig:
    """The dense prior of each keyframe (`--pipeline.datamanager.dense.*`)."""

    backend: BackendChoice = "auto"
    """Dense prior: 'mvs' (stereo), 'omnidata' (the paper's; needs its checkpoint), 'sparse' (patch depths),
    'ground-truth' (an oracle), 'none'; 'auto': 'mvs' with the tracker's poses, 'none' with fixed poses."""
    alignment: Optional[Alignment] = None
    """Alignment of the dense depth to the patch depths; None: the backend's default."""
    neighbours: int = 4
    """Keyframes nearest in time that stereo matches against."""
    min_baseline: float = 0.0
    """> 0: stereo matches only keyframes at least this fraction of the median patch depth away (a prior computed
    before such keyframes arrived is computed again); 0: the nearest in time."""
    realign_tolerance: float = 0.01
    """A prior is rescaled when its keyframe's patch depths move by more than this fraction (median ratio)."""
    omnidata_depth_checkpoint: Optional[Path] = None
    """Omnidata's DPT-Hybrid depth weights (omnidata_dpt_depth_v2.ckpt or omnidata_depth_dpt_hybrid.pth)."""
    omnidata_normal_checkpoint: Optional[Path] = None
    """Omnidata's DPT-Hybrid normal weights; without them the normals come from the aligned depth."""

    def resolved(self, fixed_poses: bool) -> "DenseStageConfig":
        """This configuration with 'auto' replaced by the backend it stands for."""
        if self.backend != "auto":
            return self
        return replace(self, backend="none" if fixed_poses else "mvs")

    @property
    def checkpoints(self) -> Checkpoints:
        return Checkpoints(self.omnidata_depth_checkpoint, self.omnidata_normal_checkpoint)


def make_dense_stage(config: DenseStageConfig, stream: FrameStream, fixed_poses: bool,
                     metric_poses: bool = False) -> "DenseStage":
    """The dense stage for a stream, its backend's needs checked first (a `DataError` names what is missing).
    `fixed_poses`: the poses are given (ground truth, a file), so there are no patch depths; `metric_poses`: they
    are the dataset's own, in metres."""
    config = config.resolved(fixed_poses)
    chosen = backend(config.backend)
    if chosen.needs_patches and fixed_poses:
        raise DataError(f"{stream.root}: the '{chosen.name}' prior needs the tracker's patches "
                        "(--pipeline.datamanager.dataparser.pose-source tracker)")
    if chosen.needs_ground_truth and not stream.has_gt_depth:
        raise DataError(f"{stream.root}: no ground-truth depth for the '{chosen.name}' prior")
    if chosen.check is not None:
        try:
            chosen.check(config.checkpoints)
        except ValueError as err:
            raise DataError(str(err)) from None
    if chosen.needs_ground_truth:
        LOGGER.warning("the '%s' dense prior is an oracle: it reads the dataset's ground truth", chosen.name)
    if chosen.metric and metric_poses and config.alignment is None:
        config = replace(config, alignment="none")  # metric depth for metric poses
    alignment = config.alignment or chosen.default_alignment
    if fixed_poses and chosen.gives_prior and alignment != "none":
        raise DataError(f"{stream.root}: the '{chosen.name}' prior's '{alignment}' alignment is to the tracker's patch "
                        "depths, which fixed poses do not have; give --pipeline.datamanager.dense.alignment none "
                        "(the depth must then be at the poses' scale) or --pipeline.datamanager.dataparser.pose-source "
                        "tracker")
    return DenseStage(config, gt_depth=stream.gt_depth)


class DenseStage:
    """Collects keyframe events and computes each keyframe's `DensePrior` once its neighbours are known."""

    def __init__(self, config: DenseStageConfig, gt_depth: Optional[Callable[[int], Optional[np.ndarray]]] = None):
        self.config = config.resolved(fixed_poses=False)
        self.backend = backend(self.config.backend)
        self._gt_depth = gt_depth
        self._model = None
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
        self._reload: Optional[Callable[[int], np.ndarray]] = None
        """Reads back the image of a keyframe whose image was dropped (`forget_images`)."""

    @property
    def lookahead(self) -> int:
        return self.config.neighbours // 2 if self.backend.needs_neighbours else 0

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

    def view(self, k: int) -> Keyframe:
        """Keyframe k at the tracker's latest pose and patch depths."""
        view = replace(self.events[k].as_keyframe(), world_from_cam=self.poses[k], patch_depth=self.patch_depth[k])
        if view.image.size == 0:
            view = replace(view, image=self._reload(k))
        return view

    def forget_images(self, reload: Callable[[int], np.ndarray]) -> None:
        """Drops the images of the keyframes that have had their prior (the caller has stored them: `reload(k)`
        reads one back where stereo matches against it again), but the newest `IMAGES_KEPT`, so that the stage's
        memory does not grow with the keyframes."""
        self._reload = reload
        done = [k for k in sorted(self.events) if k not in self.pending]
        for k in done[: max(len(done) - IMAGES_KEPT, 0)]:
            if self.events[k].image.size:
                self.events[k] = replace(self.events[k], image=NO_IMAGE)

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
        if self.backend.needs_neighbours and self.config.min_baseline > 0 and self._far_newer(k) < self.lookahead:
            self.provisional.add(k)
        return prior

    def _compute(self, k: int) -> Optional[DensePrior]:
        chosen = self.backend
        if not chosen.gives_prior:
            return None
        self.matched[k] = self.neighbours(k)
        inputs = PriorInputs(neighbours=[self.view(j) for j in self.matched[k]],
                             alignment=self.config.alignment or chosen.default_alignment)
        if chosen.needs_ground_truth:
            gt_depth = self._gt_depth(k) if self._gt_depth is not None else None
            if gt_depth is None:
                raise ValueError(f"frame {k}: no ground-truth depth for the '{chosen.name}' prior")
            inputs = replace(inputs, gt_depth=gt_depth)
        if chosen.load is not None:
            if self._model is None:
                self._model = chosen.load(self.config.checkpoints)  # loaded once, with the first prior
            inputs = replace(inputs, model=self._model)
        view = self.view(k)
        has_depth = (np.isfinite(view.patch_depth) & (view.patch_depth > 0)).any()
        if chosen.needs_patches and not has_depth:
            LOGGER.warning("keyframe %d: no patch has a depth to align to; no %s prior", k, chosen.name)
            return None
        if chosen.needs_neighbours and not inputs.neighbours:
            LOGGER.warning("keyframe %d: no neighbouring keyframe for stereo; using the patch depths alone", k)
            return SPARSE.compute(view, inputs)
        try:
            return chosen.compute(view, inputs)
        except ValueError as err:
            if chosen.needs_ground_truth:
                raise
            LOGGER.warning("keyframe %d: %s prior failed (%s); using the patch depths alone", k, chosen.name, err)
            return SPARSE.compute(view, inputs)
