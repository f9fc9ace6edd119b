"""The window's bundle adjustment problems: the whole window's (gated against outliers once initialised) and the
newest frame's alone, which places it before the window is optimised. A part of `Tracker` (it reads and writes the
tracker's window buffers: `cam_from_world`, `uv`, `inv_depth`, `frame_index` and the `edge_*` arrays)."""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from tracker.bundle_adjustment import BAProblem, bundle_adjust, pair_transforms, residual_norms
from tracker.lie import inverse
from tracker.pose_only import homogeneous_points, place_pose


class WindowOptimisation:
    """The tracker's bundle adjustment (a mixin of `Tracker`, over its buffers)."""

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
        # Slot 0 is the gauge (the first frame, then the oldest fixed pose once that has left the window).
        pose_free = torch.zeros(n, dtype=torch.bool)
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

    def _place_newest(self, iterations: int) -> None:
        """Motion-only step: the newest pose from its correspondences alone (robust, ungated; `pose_only`), so that
        the window's outlier gate measures residuals from where the frame is rather than from where the motion model
        put it."""
        if iterations <= 0:
            return
        n, e = self.n, self.num_edges
        newest = self.frame_index[n - 1]
        use = np.flatnonzero((self.edge_dst[:e] == newest) & (self.edge_src[:e] != newest)
                             & (self.edge_weight[:e, 0] > 0))
        if len(use) < 6:
            return
        pose = self._newest_placed_from(use, iterations)
        if np.isfinite(pose).all():
            self.cam_from_world[n - 1] = torch.from_numpy(pose)

    def _newest_placed_from(self, use: np.ndarray, iterations: int) -> np.ndarray:
        """cam_from_world (4, 4) of the newest frame after `iterations` steps of `pose_only.place_pose` from the edges
        `use` (indices into the edge buffers, all into the newest frame), started from its current pose."""
        n = self.n
        src, patch = np.searchsorted(self.frame_index[:n], self.edge_src[use]), self.edge_patch[use]
        world_from_cam = inverse(self.cam_from_world[:n]).numpy()
        intrinsics = self.intrinsics.numpy()
        points = homogeneous_points(world_from_cam[src], self.uv.numpy()[src, patch],
                                    self.inv_depth.numpy()[src, patch], intrinsics)
        return place_pose(self.cam_from_world[n - 1].numpy(), points, self.edge_target[use], self.edge_weight[use],
                          intrinsics, iterations, self.config.huber_px, ep=self.config.pose_damping)

    def _step_is_sane(self, previous: torch.Tensor) -> bool:
        """Rejects a bundle adjustment result that moved an old (well-constrained) pose wildly."""
        n = self.n
        if n < 3:
            return True
        old = slice(0, n - 1)
        move = (self.cam_from_world[old, :3, 3] - previous[old, :3, 3]).norm(dim=-1).max()
        scale = (previous[1:n, :3, 3] - previous[: n - 1, :3, 3]).norm(dim=-1).mean().clamp_min(1e-6)
        return bool(move < 50 * scale + 1e-3)
