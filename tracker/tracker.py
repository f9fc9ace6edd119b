"""The streaming tracker: `tracker(t, image)` per frame, then `terminate()`.

A window of at most `removal_window` frames lives in fixed, preallocated buffers (poses, patches, inverse depths,
edges). Frames leave it either by DPVO's keyframe rule (their pose is kept relative to the previous keyframe) or by
age (their pose is final), so memory is flat in the sequence length beyond the trajectory itself.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np
import torch

from tracker.bundle_adjustment import BAProblem, bundle_adjust, pair_transforms, residual_norms
from tracker.config import TrackerConfig
from tracker.correspondence import CorrespondenceOperator, FrameImage, KLTOperator
from tracker.events import KeyframeEvent, TrackingLost
from tracker.lie import inverse, se3_exp, se3_log
from tracker.patches import select_patches
from tracker.projective import apply_homography, reproject
from tracker.trajectory_io import interpolate_world_from_cam
from tracker.two_view import two_view_start

LOGGER = logging.getLogger(__name__)
Event = Union[KeyframeEvent, TrackingLost]


@dataclass(frozen=True)
class Trajectory:
    """Every frame's camera-to-world pose (OpenCV axes) in the tracker's world (the first frame's camera)."""

    timestamps: np.ndarray
    """(N,)"""
    world_from_cam: np.ndarray
    """(N, 4, 4)"""
    keyframe: np.ndarray
    """(N,) bool: the frame was kept by the keyframe rule"""
    lost: np.ndarray
    """(N,) bool: tracking was lost at the frame (its pose was coasted)"""


def rescale_pixels(uv: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(..., 2) pixel coordinates (a principal point too) in an image resized by `scale` (2,) per axis, pixel
    centres at integers."""
    return (uv + 0.5) * scale - 0.5


class Tracker:
    """DPVO-style sparse patch visual odometry with a pluggable correspondence operator."""

    def __init__(self, config: TrackerConfig, intrinsics, operator: Optional[CorrespondenceOperator] = None):
        """intrinsics: fx fy cx cy at the size of the images that will be passed in."""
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
            highpass_sigma=config.klt_highpass_sigma or 0.0)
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
        frame = self.operator.prepare(self._working_image(image))
        events: list[Event] = []

        if not self.initialized and self.n > 0:
            trackable, moved = self._probe_motion(frame)
            if not trackable and self.n == 1:
                # A textureless first frame: start again from this one (the skipped frames share its pose).
                self.relative[int(self.frame_index[0])] = (index, np.eye(4))
                self._remove_slot(0, relative_to=None, keep_pose=False)
            elif not moved:
                # Motion probe: a static start is skipped, its pose that of the last accepted frame.
                self.relative[index] = (int(self.frame_index[self.n - 1]), np.eye(4))
                return events

        self._append(index, frame, image)
        good = self._add_edges(self.n - 1)
        if not self.initialized:
            if self.n >= self.config.init_frames:
                self._initialise()
                self.initialized = True
                LOGGER.info("tracker initialised on %d frames", self.n)
                # The initial frames older than the first one the keyframe rule will test are keyframes now.
                events.extend(self._event(s) for s in range(self.n - self.config.keyframe_index + 1))
            return events

        if good < self.config.min_good_edges:
            events.append(self._lose_frame(index, f"{good} good correspondences"))
            return events
        before = self._window_state()
        self._optimise(self.config.iterations)
        if not torch.isfinite(self.cam_from_world[: self.n]).all() or not self._step_is_sane(before[0]):
            self._restore(before)
            events.append(self._lose_frame(index, "bundle adjustment diverged"))
            return events
        self.lost_streak = 0
        events.extend(self._keyframe_rule())
        self._drop_old_frames()
        return events

    def terminate(self) -> tuple[Trajectory, list[KeyframeEvent]]:
        """Final optimisation; returns the trajectory of every frame and the events of the last keyframes."""
        events: list[KeyframeEvent] = []
        if self.n >= 2:
            self._optimise(self.config.init_iterations)
        for slot in range(self.n):
            index = int(self.frame_index[slot])
            if index not in self.secured:
                events.append(self._event(slot))
        return self.trajectory(), events

    def trajectory(self) -> Trajectory:
        """The current estimate of every frame seen so far."""
        count = len(self.timestamps)
        current = {int(self.frame_index[s]): self.cam_from_world[s].numpy() for s in range(self.n)}
        memo: dict[int, tuple[np.ndarray, bool]] = {}
        settled = self._settled_cam_from_world

        def resolve(index: int) -> tuple[np.ndarray, bool]:
            """(cam_from_world, settled): settled when nothing it depends on is still in the window."""
            if index in settled:
                return settled[index], True
            if index in memo:
                return memo[index]
            if index in current:
                out, fixed = current[index], False
            elif index in self.final_cam_from_world:
                out, fixed = self.final_cam_from_world[index], True
            elif index in self.relative:
                ref, rel = self.relative[index]
                base, fixed = resolve(ref)
                out = rel @ base
                if index in self.relative_next:
                    nxt, rel_next, fraction = self.relative_next[index]
                    other, fixed_next = resolve(nxt)
                    out = np.linalg.inv(interpolate_world_from_cam(np.linalg.inv(out), np.linalg.inv(rel_next @ other),
                                                                   fraction))
                    fixed = fixed and fixed_next
            else:  # never accepted (e.g. a sequence that ended before anything moved)
                out, fixed = self.anchor, False
            if fixed:
                settled[index] = out
            memo[index] = (out, fixed)
            return out, fixed

        poses = np.stack([np.linalg.inv(resolve(i)[0]) for i in range(count)]) if count else np.zeros((0, 4, 4))
        return Trajectory(
            timestamps=np.array(self.timestamps),
            world_from_cam=poses,
            keyframe=np.array([i in self.keyframes or i in current for i in range(count)], bool),
            lost=np.array([i in self.lost for i in range(count)], bool),
        )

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

    # ---- edges ----------------------------------------------------------------------------------------------------

    def _reprojections(self, pairs: list[tuple[int, int]]) -> np.ndarray:
        """(len(pairs), M, 2): the current reprojections of the patches of each pair's source slot into its target
        slot, in one batched transfer."""
        M = self.config.patches_per_frame
        src = torch.tensor([a for a, _ in pairs])
        dst = torch.tensor([b for _, b in pairs])
        j_from_i = self.cam_from_world[dst] @ inverse(self.cam_from_world[src])  # (P, 4, 4)
        guess, _ = reproject(j_from_i.repeat_interleave(M, 0), self.uv[src].reshape(-1, 2),
                             self.inv_depth[src].reshape(-1), self.intrinsics)
        return guess.numpy().reshape(len(pairs), M, 2)

    def _add_edges(self, new: int) -> int:
        """Measures the edges of the new slot (the patches of the last `patch_lifetime` slots into it, its own patches
        into the last `backward_edges` slots); returns how many got weight. One call of the operator, or, with
        `klt_guided_levels` once initialised, the newest pair first, a homography from its reprojections to its
        matches, then the older pairs from reprojections corrected by it (see the config)."""
        forward = [(slot, new) for slot in range(max(0, new - self.config.patch_lifetime), new)]
        backward = [(new, slot) for slot in range(max(0, new - self.config.backward_edges), new)]
        if not (self.initialized and self.config.klt_guided_levels is not None and len(forward) > 1):
            pairs = []
            for slot in range(max(0, new - self.config.patch_lifetime), new):
                pairs.append((slot, new))
                if slot >= new - self.config.backward_edges:
                    pairs.append((new, slot))
            return self._measure(pairs)[0]
        first_edge = self.num_edges
        good, guess = self._measure(forward[-1:])
        H = self._guess_correction(first_edge, guess[0])
        self.guided_frames[0 if H is not None else 1] += 1
        return good + self._measure(forward[:-1], correction=H)[0] + self._measure(backward)[0]

    def _measure(self, pairs: list[tuple[int, int]], correction: Optional[np.ndarray] = None
                 ) -> tuple[int, np.ndarray]:
        """Runs the operator on `pairs` (source slot, target slot) and appends their edges; returns how many got
        weight and the reprojections (P, M, 2) it started from. `correction`: a homography applied to the
        reprojections before the operator starts from them, which it is told are guided."""
        if not pairs:
            return 0, np.zeros((0, self.config.patches_per_frame, 2))
        guess = self._reprojections(pairs)  # (P, M, 2)
        guided = correction is not None
        if guided:
            guess = apply_homography(correction, guess)
        src, dst = np.array(pairs).T
        hint = {"guided": True} if guided else {}  # (operators without the hint are called as before)
        delta, weight = self.operator.correct([self.images[a] for a in src], [self.images[b] for b in dst],
                                              self.uv[src].numpy(), guess, **hint)
        P, M = guess.shape[:2]
        e, m = self.num_edges, P * M
        if e + m > len(self.edge_src):
            raise RuntimeError("edge buffer full")  # cannot happen with the window's bounds
        self.edge_src[e : e + m] = np.repeat(self.frame_index[src], M)
        self.edge_patch[e : e + m] = np.tile(np.arange(M), P)
        self.edge_dst[e : e + m] = np.repeat(self.frame_index[dst], M)
        self.edge_target[e : e + m] = (guess + delta).reshape(m, 2)
        self.edge_weight[e : e + m] = weight.reshape(m, 2)
        self.num_edges += m
        return int((weight[..., 0] > 0).sum()), guess

    def _guess_correction(self, first_edge: int, guess: np.ndarray) -> Optional[np.ndarray]:
        """A homography (3, 3) from the newest pair's reprojections `guess` (M, 2) to its correspondences (its edges
        stored from `first_edge` on), least squares over the weighted edges; None where fewer than 12 have weight or
        where it leaves the 90th percentile of their residuals over `klt_guided_fit_px` (the new frame's pose error
        is not a rotation alone: fast translation, parallax)."""
        import cv2

        M = self.config.patches_per_frame
        good = self.edge_weight[first_edge : first_edge + M, 0] > 0
        if good.sum() < 12:
            return None
        src = guess[good].astype(np.float64)
        dst = self.edge_target[first_edge : first_edge + M][good]
        H, _ = cv2.findHomography(src, dst, 0)
        if H is None or not np.isfinite(H).all():
            return None
        residual = np.linalg.norm(apply_homography(H, src) - dst, axis=-1)
        return H if np.percentile(residual, 90) <= self.config.klt_guided_fit_px else None

    def _remove_edges(self, keep: np.ndarray) -> None:
        count = int(keep.sum())
        for name in ("edge_src", "edge_patch", "edge_dst", "edge_target", "edge_weight"):
            array = getattr(self, name)
            array[:count] = array[: self.num_edges][keep]
        self.num_edges = count

    # ---- optimisation ---------------------------------------------------------------------------------------------

    def _problem(self, gated: bool = False) -> BAProblem:
        """The window's bundle adjustment problem; `gated`: without the edges whose current reprojection lies over
        `outlier_px` from their correspondence."""
        n, M = self.n, self.config.patches_per_frame
        e = self.num_edges
        index = self.frame_index[:n]
        src_slot = np.searchsorted(index, self.edge_src[:e])
        dst_slot = np.searchsorted(index, self.edge_dst[:e])
        weight = self.edge_weight[:e]
        use = weight[:, 0] > 0
        if gated and self.config.outlier_px > 0:
            use &= self._residual_norms(src_slot, dst_slot) <= self.config.outlier_px
        pose_free = torch.zeros(n, dtype=torch.bool)
        # Slot 0 is the gauge (the first frame, then the oldest fixed pose once that has left the window).
        pose_free[max(1, n - self.config.optimization_window) :] = True
        return BAProblem(
            intrinsics=self.intrinsics,
            uv=self.uv[:n].reshape(n * M, 2),
            patch_frame=torch.arange(n).repeat_interleave(M),
            edge_patch=torch.from_numpy(src_slot[use] * M + self.edge_patch[:e][use]),
            edge_frame=torch.from_numpy(dst_slot[use]),
            target=torch.from_numpy(self.edge_target[:e][use]),
            weight=torch.from_numpy(weight[use]),
            pose_free=pose_free,
            depth_free=torch.ones(n * M, dtype=torch.bool),
        )

    def _residual_norms(self, src_slot: np.ndarray, dst_slot: np.ndarray) -> np.ndarray:
        """(E,) pixels between each edge's current reprojection and its correspondence (inf where it lands behind
        or too close to the camera); src_slot, dst_slot (E,) the edges' slots. The transforms are formed once per
        pair of slots, not per edge."""
        n, e = self.n, self.num_edges
        src, patch = torch.from_numpy(src_slot), torch.from_numpy(self.edge_patch[:e])
        r = residual_norms(self.uv[src, patch], self.inv_depth[src, patch], torch.from_numpy(self.edge_target[:e]),
                           torch.from_numpy(dst_slot * n + src_slot), pair_transforms(self.cam_from_world[:n]),
                           self.intrinsics)
        return r.numpy()

    def _optimise(self, iterations: int, gated: Optional[bool] = None) -> float:
        """Runs bundle adjustment over the window; returns the cost of its last linearisation (inf: no edges).
        `gated` (default: once initialised): see `_problem`."""
        n, M = self.n, self.config.patches_per_frame
        problem = self._problem(self.initialized if gated is None else gated)
        if len(problem.edge_patch) == 0:
            return float("inf")
        poses, inv_depth, cost = bundle_adjust(
            problem, self.cam_from_world[:n].clone(), self.inv_depth[:n].reshape(n * M).clone(),
            iterations=iterations, huber=self.config.huber_px, ep=self.config.pose_damping,
        )
        self.cam_from_world[:n] = poses
        self.inv_depth[:n] = inv_depth.reshape(n, M)
        return float(cost)

    def _step_is_sane(self, previous: torch.Tensor) -> bool:
        """Rejects a bundle adjustment result that moved an old (well-constrained) pose wildly."""
        n = self.n
        if n < 3:
            return True
        old = slice(0, n - 1)
        move = (self.cam_from_world[old, :3, 3] - previous[old, :3, 3]).norm(dim=-1).max()
        scale = (previous[1:n, :3, 3] - previous[: n - 1, :3, 3]).norm(dim=-1).mean().clamp_min(1e-6)
        return bool(move < 50 * scale + 1e-3)

    # ---- keyframes, window, loss --------------------------------------------------------------------------------------

    def _flow_magnitude(self, i: int, j: int) -> float:
        """DPVO's motion magnitude from slot i to j: half full flow, half translation-only flow, at 1/4 resolution."""
        uv = self.uv[i]
        m = len(uv)
        j_from_i = self.cam_from_world[j] @ inverse(self.cam_from_world[i][None])[0]
        full, _ = reproject(j_from_i.expand(m, 4, 4), uv, self.inv_depth[i], self.intrinsics)
        t_only = torch.eye(4, dtype=torch.float64)
        t_only[:3, 3] = j_from_i[:3, 3]
        trans, _ = reproject(t_only.expand(m, 4, 4), uv, self.inv_depth[i], self.intrinsics)
        flow = 0.5 * (full - uv).norm(dim=-1) + 0.5 * (trans - uv).norm(dim=-1)
        return float(flow[torch.isfinite(flow)].mean()) * 0.25

    def _keyframe_rule(self) -> list[KeyframeEvent]:
        k = self.n - self.config.keyframe_index
        if k < 1 or k + 1 >= self.n:
            return []
        i, j = k - 1, k + 1
        motion = 0.5 * (self._flow_magnitude(i, j) + self._flow_magnitude(j, i))
        if motion < self.config.keyframe_threshold:
            self._remove_slot(k, relative_to=i, next_to=j)
            return []
        self.keyframes.add(int(self.frame_index[k]))
        return [self._event(k)]

    def _event(self, slot: int) -> KeyframeEvent:
        index = int(self.frame_index[slot])
        self.secured.add(index)
        self.keyframes.add(index)
        window = slice(0, slot + 1)
        window_depth = 1.0 / self.inv_depth[window].numpy()
        window_world_from_cam = inverse(self.cam_from_world[window]).numpy()
        return KeyframeEvent(
            frame_index=index,
            timestamp=self.timestamps[index],
            image=self.rgb[slot],
            intrinsics=self.input_intrinsics.numpy().copy(),
            world_from_cam=window_world_from_cam[-1],
            patch_uv=self._to_input_pixels(self.uv[slot].numpy().copy()),
            patch_depth=window_depth[-1],
            window_frame_indices=self.frame_index[window].copy(),
            window_world_from_cam=window_world_from_cam,
            window_patch_depth=window_depth,
        )

    def _remove_slot(self, slot: int, relative_to: Optional[int], keep_pose: bool = True,
                     next_to: Optional[int] = None) -> None:
        """Takes a slot out of the window: its pose is kept relative to `relative_to`'s frame (and, with `next_to`,
        also to that later frame's: the final pose blends the two, so that a removed frame follows both neighbours as
        bundle adjustment goes on moving them), or as final (unless keep_pose is False, where the caller has recorded
        it)."""
        index = int(self.frame_index[slot])

        def relative_pose(other: int) -> np.ndarray:  # this slot's cam_from_world in the other slot's camera frame
            return (self.cam_from_world[slot] @ inverse(self.cam_from_world[other][None])[0]).numpy()

        if keep_pose and relative_to is not None:
            before = int(self.frame_index[relative_to])
            self.relative[index] = (before, relative_pose(relative_to))
            if next_to is not None:
                after = int(self.frame_index[next_to])
                self.relative_next[index] = (after, relative_pose(next_to), (index - before) / (after - before))
        elif keep_pose:
            self.final_cam_from_world[index] = self.cam_from_world[slot].numpy().copy()
        e = self.num_edges
        self._remove_edges((self.edge_src[:e] != index) & (self.edge_dst[:e] != index))
        n = self.n
        for buffer in (self.cam_from_world, self.uv, self.inv_depth):
            buffer[slot : n - 1] = buffer[slot + 1 : n].clone()
        self.frame_index[slot : n - 1] = self.frame_index[slot + 1 : n]
        self.images[slot : n - 1] = self.images[slot + 1 : n]
        self.rgb[slot : n - 1] = self.rgb[slot + 1 : n]
        self.frame_index[n - 1] = -1
        self.images[n - 1] = self.rgb[n - 1] = None
        self.n -= 1

    def _drop_old_frames(self) -> None:
        while self.n > self.config.removal_window:
            self._remove_slot(0, relative_to=None)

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
        return TrackingLost(index, self.timestamps[index], reason, reinit)
