"""The streaming tracker: `tracker(t, image)` per frame, then `terminate()`.

A window of at most `removal_window` frames lives in fixed, preallocated buffers (poses, patches, inverse depths,
edges). Frames leave it either by DPVO's keyframe rule (their pose is kept relative to the previous keyframe) or by
age (their pose is final), so memory is flat in the sequence length beyond the trajectory itself.
"""

from __future__ import annotations

import logging
from typing import Optional, Union

import numpy as np
import torch

from tracker.config import TrackerConfig
from tracker.correspondence import CorrespondenceOperator, FrameImage, KLTOperator
from tracker.events import KeyframeEvent, TrackingLost
from tracker.lie import inverse, se3_exp, se3_log
from tracker.global_refinement import GlobalSettings, refine_globally
from tracker.measurement import EdgeMeasurement
from tracker.measurement_archive import MeasurementArchive
from tracker.optimisation import WindowOptimisation
from tracker.patches import select_patches
from tracker.threads import one_thread_each
from tracker.trajectory import Trajectory
from tracker.window import SlidingWindow
from tracker.two_view import two_view_start

LOGGER = logging.getLogger(__name__)
Event = Union[KeyframeEvent, TrackingLost]


def rescale_pixels(uv: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(..., 2) pixel coordinates (a principal point too) in an image resized by `scale` (2,) per axis, pixel
    centres at integers."""
    return (uv + 0.5) * scale - 0.5


class Tracker(EdgeMeasurement, WindowOptimisation, SlidingWindow):
    """DPVO-style sparse patch visual odometry with a pluggable correspondence operator."""

    def __init__(self, config: TrackerConfig, intrinsics, operator: Optional[CorrespondenceOperator] = None):
        """intrinsics: fx fy cx cy at the size of the images that will be passed in. Keeps torch and numpy's BLAS
        on one thread in this process from here on (`tracker.threads`)."""
        one_thread_each()
        self.config = config
        self.input_intrinsics = torch.as_tensor(np.asarray(intrinsics, np.float64))
        valid = torch.isfinite(self.input_intrinsics).all() and (self.input_intrinsics[:2] > 0).all()
        if self.input_intrinsics.shape != (4,) or not valid:
            raise ValueError(f"intrinsics must be 4 finite values fx fy cx cy with fx, fy > 0, got {intrinsics}")
        # The intrinsics at the working size (`max_pixels`), set at the first frame, in whose pixels the patch
        # coordinates are; working_size: the (width, height) frames are tracked at, None where it is the input's.
        self.intrinsics = self.input_intrinsics.clone()
        self.working_size: Optional[tuple[int, int]] = None
        self.operator = operator or KLTOperator(
            config.klt_window, config.klt_levels, config.forward_backward_px,
            backward_levels=config.klt_backward_levels, guided_levels=config.klt_guided_levels,
            smooth_sigma=config.klt_smooth_sigma, highpass_sigma=config.klt_highpass_sigma,
            brightness=config.klt_brightness, native=config.klt_kernel, warp=config.klt_warp)
        self.rng = np.random.default_rng(config.seed)
        B, M = config.removal_window + 1, config.patches_per_frame
        self.capacity = B
        # Window buffers (slot order = time order).
        self.n = 0
        self.frame_index = np.full(B, -1, np.int64)
        self.cam_from_world = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
        self.uv = torch.zeros(B, M, 2, dtype=torch.float64)
        self.inv_depth = torch.ones(B, M, dtype=torch.float64)
        self.images: list[Optional[FrameImage]] = [None] * B
        self.rgb: list[Optional[np.ndarray]] = [None] * B
        # Edges: (source frame's stream index, patch number, target frame's stream index, target uv, weight).
        E = B * M * 2 * (config.patch_lifetime + 1)
        self.edge_src = np.zeros(E, np.int64)
        self.edge_patch = np.zeros(E, np.int64)
        self.edge_dst = np.zeros(E, np.int64)
        self.edge_target = np.zeros((E, 2))
        self.edge_weight = np.zeros((E, 2))
        self.num_edges = 0
        # What leaves the window, for the bundle adjustment of the whole sequence (`global_iterations`).
        self.archive: Optional[MeasurementArchive] = MeasurementArchive() if config.global_iterations > 0 else None
        # Whole-sequence bookkeeping (grows with the trajectory only).
        self.timestamps: list[float] = []
        self.final_cam_from_world: dict[int, np.ndarray] = {}
        self.relative: dict[int, tuple[int, np.ndarray]] = {}
        # Frames the keyframe rule removed, also kept relative to the frame after them: (frame, cam_from_world of the
        # removed frame relative to it, fraction of the way from the previous frame to it).
        self.relative_next: dict[int, tuple[int, np.ndarray, float]] = {}
        # Poses that can no longer change (every frame they depend on has left the window): computed once.
        self._settled_cam_from_world: dict[int, np.ndarray] = {}
        self.keyframes: set[int] = set()
        self.lost: set[int] = set()
        self.secured: set[int] = set()
        self.initialized = False
        self.initialisations = 0
        """How many times the tracker has initialised (again after a lost streak)."""
        self.segment_starts: list[int] = [0]
        """The first frame of each segment: the stream's, then each frame after a loss that re-initialises (segments
        share no edge; each has its own gauge)."""
        self.static_frames = 0
        """Frames skipped before initialisation for too little motion to the last accepted frame."""
        self.textureless_frames = 0
        """Frames skipped before initialisation for too few trackable patches."""
        self.lost_streak = 0
        self.guided_frames = [0, 0]  # frames measured guided / not (the homography's fit failed), klt_guided_levels
        self.image_shape: Optional[tuple[int, int]] = None
        self.anchor = np.eye(4)  # cam_from_world where a (re-)initialised segment starts

    # ---- streaming API ---------------------------------------------------------------------------------------------

    def __call__(self, timestamp: float, image: np.ndarray) -> list[Event]:
        """Tracks one (H, W, 3) uint8 RGB frame; returns the events it produced."""
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"frame {len(self.timestamps)}: expected (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
        if self.image_shape is None:
            self.image_shape = image.shape[:2]
            self._choose_working_size()
        elif image.shape[:2] != self.image_shape:
            raise ValueError(
                f"frame {len(self.timestamps)}: size {image.shape[1]}x{image.shape[0]} differs from the first frame's "
                f"{self.image_shape[1]}x{self.image_shape[0]}"
            )
        index = len(self.timestamps)
        self.timestamps.append(float(timestamp))
        if self.archive is not None:
            self.archive.forget_before(index - self.config.global_frames)
        frame = self.operator.prepare(self._working_image(image))
        events: list[Event] = []

        if not self.initialized and self.n > 0:
            trackable, moved = self._probe_motion(frame)
            if not trackable and self.n == 1:
                # A textureless first frame: start again from this one (the skipped frames share its pose).
                self.textureless_frames += 1
                self.relative[int(self.frame_index[0])] = (index, np.eye(4))
                self._remove_slot(0, relative_to=None, keep_pose=False)
            elif not moved:
                # Motion probe: a static start is skipped, its pose that of the last accepted frame.
                self.static_frames += 1
                self.relative[index] = (int(self.frame_index[self.n - 1]), np.eye(4))
                return events

        self._append(index, frame, image)
        good = self._add_edges(self.n - 1)
        if not self.initialized:
            if self.n >= self.config.init_frames or self._init_baseline_reached():
                self._initialise()
                self.initialized = True
                self.initialisations += 1
                LOGGER.info("tracker initialised on %d frames", self.n)
                # The initial frames older than the first one the keyframe rule will test are keyframes now.
                events.extend(self._event(s) for s in range(self.n - self.config.keyframe_index + 1))
            return events

        if good < self.config.min_good_edges:
            events.append(self._lose_frame(index, f"{good} good correspondences"))
            return events
        before = self._window_state()
        self._place_newest(self.config.newest_pose_iterations)
        self._optimise(self.config.iterations)
        if not torch.isfinite(self.cam_from_world[: self.n]).all() or not self._step_is_sane(before[0]):
            self._restore(before)
            events.append(self._lose_frame(index, "bundle adjustment diverged"))
            return events
        self.lost_streak = 0
        events.extend(self._keyframe_rule())
        self._drop_old_frames()
        return events

    def skip(self, timestamp: float) -> list[Event]:
        """A frame that could not be read: it is marked lost and keeps the last frame's pose."""
        index = len(self.timestamps)
        self.timestamps.append(float(timestamp))
        self.lost.add(index)
        if self.n > 0:
            self.relative[index] = (int(self.frame_index[self.n - 1]), np.eye(4))
        return []

    def initialisation_failure(self) -> Optional[str]:
        """Why the tracker has not initialised (None once it has)."""
        if self.initialisations > 0:
            return None
        return (f"the tracker could not initialise in {len(self.timestamps)} frames ({self.static_frames} without "
                f"motion: a static camera?; {self.textureless_frames} without texture to track)"
                + ("; stopped waiting for motion" if self.gave_up else ""))

    @property
    def gave_up(self) -> bool:
        """The first initialisation has waited `init_patience` frames for motion and texture."""
        patience = self.config.init_patience
        return self.initialisations == 0 and patience > 0 and len(self.timestamps) >= patience

    def terminate(self) -> tuple[Trajectory, list[KeyframeEvent]]:
        """Final optimisation (of the window, then with `global_iterations` of the whole sequence); returns the
        trajectory of every frame and the events of the last keyframes (their poses the window's)."""
        events: list[KeyframeEvent] = []
        if self.n >= 2:
            self._optimise(self.config.init_iterations)
        for slot in range(self.n):
            index = int(self.frame_index[slot])
            if index not in self.secured:
                events.append(self._event(slot))
        trajectory = self.trajectory()
        if self.archive is not None and self.initialisations > 0:
            e = self.num_edges  # the window's edges and patches join the archive
            self.archive.add_edges(self.edge_src[:e], self.edge_patch[:e], self.edge_dst[:e], self.edge_target[:e],
                                   self.edge_weight[:e])
            for slot in range(self.n):
                self.archive.add_patches(int(self.frame_index[slot]), self.uv[slot].numpy(),
                                         self.inv_depth[slot].numpy())
            c = self.config
            trajectory = refine_globally(trajectory, self.archive, self.intrinsics.numpy(), c.patches_per_frame,
                                         GlobalSettings(c.global_iterations, c.huber_px, c.outlier_px, c.pose_damping))
        return trajectory, events


    # ---- frames and patches --------------------------------------------------------------------------------------

    def _choose_working_size(self) -> None:
        """Frames of more than `max_pixels` pixels are tracked downscaled to about that many (the window, flow and
        keyframe thresholds are in pixels of a 320x240 frame, as NeRF-VO runs DPVO on 7-Scenes and TUM); intrinsics
        are scaled as the image (pixel centres at +0.5)."""
        h, w = self.image_shape
        if not self.config.max_pixels or h * w <= self.config.max_pixels:
            return
        s = float(np.sqrt(self.config.max_pixels / (h * w)))
        size = (max(1, round(w * s)), max(1, round(h * s)))
        scale = np.array([size[0] / w, size[1] / h])
        fx, fy, cx, cy = self.input_intrinsics.numpy()
        self.intrinsics = torch.from_numpy(np.concatenate([np.array([fx, fy]) * scale,
                                                           rescale_pixels(np.array([cx, cy]), scale)]))
        self.working_size = size
        LOGGER.info("tracking %dx%d frames at %dx%d", w, h, *size)

    def _working_image(self, image: np.ndarray) -> np.ndarray:
        if self.working_size is None:
            return image
        import cv2

        return cv2.resize(image, self.working_size, interpolation=cv2.INTER_AREA)

    def _to_input_pixels(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) pixel coordinates at the working size -> at the input's size."""
        if self.working_size is None:
            return uv
        h, w = self.image_shape
        return rescale_pixels(uv, np.array([w / self.working_size[0], h / self.working_size[1]]))

    def _probe_motion(self, frame: FrameImage) -> tuple[bool, bool]:
        """(enough correspondences to the last accepted frame, median flow above the motion probe's bound)."""
        slot = self.n - 1
        uv = self.uv[slot].numpy()
        delta, weight = (a[0] for a in self.operator.correct([self.images[slot]], [frame], uv[None], uv[None]))
        good = weight[:, 0] > 0
        if good.sum() < self.config.min_good_edges:
            return False, False
        return True, float(np.median(np.linalg.norm(delta[good], axis=1))) >= self.config.motion_probe_px

    def _append(self, index: int, frame: FrameImage, image: np.ndarray) -> None:
        slot = self.n
        self.n += 1
        self.frame_index[slot] = index
        self.images[slot] = frame
        self.rgb[slot] = image
        if slot == 0:
            self.cam_from_world[0] = torch.from_numpy(self.anchor)
        elif slot == 1 or not self.initialized:
            self.cam_from_world[slot] = self.cam_from_world[slot - 1]
        else:
            self.cam_from_world[slot] = self._motion_model(slot)
        grey = frame.grey.astype(np.float32)
        self.uv[slot] = torch.from_numpy(
            select_patches(grey, self.config.patches_per_frame, self.rng, self.config.patch_selection,
                           min_isotropy=self.config.min_texture_isotropy, window=self.config.klt_window)
        )
        if self.initialized and slot >= 1:
            recent = self.inv_depth[max(0, slot - 3) : slot]
            self.inv_depth[slot] = recent.median()
        else:
            self.inv_depth[slot] = torch.from_numpy(1.0 + 0.05 * self.rng.standard_normal(self.config.patches_per_frame))

    def _initialise(self) -> None:
        """The initial bundle adjustment, run twice: from DPVO's flat start and from the two-view start; the two-view
        result is kept where its cost is lower by `init_two_view_gain`. Either can settle in a local minimum: the flat
        start on the seed-2 benchmark room (cost 379 with exact correspondences, against 0 from the two-view start),
        the two-view start where its essential matrix is off (small baselines)."""
        flat = self._window_state()
        cost_flat = self._optimise(self.config.init_iterations)
        result_flat = self._window_state()
        self._restore(flat)
        if self._start_from_two_views():
            cost_two_view = self._optimise(self.config.init_iterations)
            LOGGER.info("initialisation: cost %.4g from flat depths, %.4g from two views", cost_flat, cost_two_view)
            if not cost_two_view < (1.0 - self.config.init_two_view_gain) * cost_flat:
                self._restore(result_flat)
        else:
            self._restore(result_flat)
        if self.config.outlier_px > 0:  # then without the correspondences that the solution found wrong
            self._optimise(self.config.init_iterations, gated=True)

    def _init_baseline_reached(self) -> bool:
        """Before `init_frames`, from the third frame on: the first frame's patches found in the newest frame have
        moved `init_flow_px` there (median). Fast motion then starts from frames that still overlap."""
        if self.config.init_flow_px <= 0 or self.n < 3:
            return False
        e = self.num_edges
        found = ((self.edge_src[:e] == self.frame_index[0]) & (self.edge_dst[:e] == self.frame_index[self.n - 1])
                 & (self.edge_weight[:e, 0] > 0))
        if found.sum() < self.config.min_good_edges:
            return False
        flow = self.edge_target[:e][found] - self.uv[0, self.edge_patch[:e][found]].numpy()
        return float(np.median(np.linalg.norm(flow, axis=1))) >= self.config.init_flow_px

    def _window_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """A copy of the window's poses and inverse depths, for `_restore`."""
        return self.cam_from_world[: self.n].clone(), self.inv_depth[: self.n].clone()

    def _restore(self, state: tuple[torch.Tensor, torch.Tensor]) -> None:
        self.cam_from_world[: self.n], self.inv_depth[: self.n] = state

    def _start_from_two_views(self) -> bool:
        """Before the initial bundle adjustment: the relative pose of the first and last initial frames and the first
        frame's inverse depths from their correspondences (`two_view`); the frames between placed along that motion in
        proportion to their index, every other patch at the median inverse depth. Left flat (DPVO's start) where the
        two views are degenerate."""
        first, last = 0, self.n - 1
        e = self.num_edges
        use = ((self.edge_src[:e] == self.frame_index[first]) & (self.edge_dst[:e] == self.frame_index[last])
               & (self.edge_weight[:e, 0] > 0))
        patch = self.edge_patch[:e][use]
        start = two_view_start(self.uv[first, patch].numpy(), self.edge_target[:e][use], self.intrinsics.numpy())
        if start is None:
            LOGGER.info("initialisation: the two views are degenerate; bundle adjustment starts from flat depths")
            return False
        base = self.cam_from_world[first].clone()
        xi = se3_log(torch.from_numpy(start.last_from_first)[None])[0]
        span = float(self.frame_index[last] - self.frame_index[first])
        for slot in range(first + 1, last + 1):
            fraction = float(self.frame_index[slot] - self.frame_index[first]) / span
            self.cam_from_world[slot] = se3_exp(fraction * xi[None])[0] @ base
        triangulated = torch.from_numpy(start.inv_depth)
        median = float(torch.nanmedian(triangulated))
        self.inv_depth[first + 1 : last + 1] = median
        self.inv_depth[first] = median
        self.inv_depth[first, torch.from_numpy(patch)] = torch.where(torch.isfinite(triangulated), triangulated, median)
        LOGGER.info("initialisation: two-view start from %d triangulated patches", start.inliers)
        return True

    def _motion_model(self, slot: int) -> torch.Tensor:
        """DPVO's damped constant velocity: Exp(damping * Log(P1 P2^-1)) P1 (P1, P2 the last two poses)."""
        P1, P2 = self.cam_from_world[slot - 1], self.cam_from_world[slot - 2]
        xi = se3_log((P1 @ inverse(P2))[None])[0]
        return se3_exp(self.config.motion_damping * xi[None])[0] @ P1

    # ---- keyframes, window, loss --------------------------------------------------------------------------------------

    def _lose_frame(self, index: int, reason: str) -> TrackingLost:
        """Coasts the new frame on the motion model, takes it out of the graph, and re-initialises after a streak."""
        slot = self.n - 1
        coasted = self.cam_from_world[slot].clone()
        self.lost.add(index)
        self.lost_streak += 1
        self._remove_slot(slot, relative_to=None)
        self.final_cam_from_world[index] = coasted.numpy()
        reinit = self.lost_streak > self.config.max_lost_frames
        LOGGER.warning("tracking lost at frame %d (%s)%s", index, reason, "; re-initialising" if reinit else "")
        if reinit:
            while self.n > 0:
                self._remove_slot(0, relative_to=None)
            self.num_edges = 0
            self.initialized = False
            self.lost_streak = 0
            self.anchor = coasted.numpy()
            self.segment_starts.append(index + 1)
        return TrackingLost(index, self.timestamps[index], reason, reinit)
