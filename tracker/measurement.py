"""Measuring the patch graph's edges: each new frame's correspondences from the operator, stored in the tracker's
fixed edge buffers. A part of `Tracker` (it reads and writes the tracker's window buffers: `cam_from_world`, `uv`,
`inv_depth`, `images`, `frame_index` and the `edge_*` arrays)."""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from tracker.lie import inverse
from tracker.projective import apply_homography, reproject_pairs, transfer_pairs, transfer_pairs_with_jacobian
from tracker.two_view import relative_rotation, rotate_pixels

ROTATION_EXPLAINS = 0.5
"""A turn starts an initial frame where it leaves at most this share of the newest pair's median flow (on the suite:
0.05-0.1 hand-held, 0.9-1.2 on the streets)."""


class EdgeMeasurement:
    """The tracker's edge measurement (a mixin of `Tracker`, over its buffers)."""

    def _reprojections(self, pairs: list[tuple[int, int]], jacobian: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """(len(pairs), M, 2), (len(pairs), M), (len(pairs), M, 2, 2) or None: the current reprojections of the
        patches of each pair's source slot into its target slot, whether each lies in front of the target camera,
        and with `jacobian` the reprojection's d(uv_target) / d(uv_source) (`transfer_pairs_with_jacobian`)."""
        src = np.array([a for a, _ in pairs])
        dst = np.array([b for _, b in pairs])
        cam_from_world = self.cam_from_world.numpy()
        j_from_i = cam_from_world[dst] @ inverse(self.cam_from_world[src]).numpy()  # (P, 4, 4)
        uv, inv_depth, intrinsics = self.uv.numpy()[src], self.inv_depth.numpy()[src], self.intrinsics.numpy()
        if jacobian:
            return transfer_pairs_with_jacobian(j_from_i, uv, inv_depth, intrinsics)
        return (*transfer_pairs(j_from_i, uv, inv_depth, intrinsics), None)

    def _add_edges(self, new: int) -> int:
        """Measures the edges of the new slot (the patches of the last `patch_lifetime` slots into it, its own patches
        into the last `backward_edges` slots); returns how many got weight. One call of the operator, or, with
        `klt_guided_levels` once initialised, the newest pair first, a homography from its reprojections to its
        matches, then the older pairs from reprojections corrected by it (see the config)."""
        forward = [(slot, new) for slot in range(max(0, new - self.config.patch_lifetime), new)]
        backward = [(new, slot) for slot in range(max(0, new - self.config.backward_edges), new)]
        if not self.initialized and self.config.init_rotation_start and len(forward) > 1:
            first_edge = self.num_edges
            good = self._measure(forward[-1:])[0]
            self._rotate_newest_from(first_edge)
            return good + self._measure(forward[:-1])[0] + self._measure(backward)[0]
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
        guided = H is not None or (self.config.klt_pose_guided_share > 0 and self._guess_pose(first_edge))
        self.guided_frames[0 if guided else 1] += 1
        return good + self._measure(forward[:-1], correction=H, guided=guided)[0] + self._measure(backward)[0]

    def _measure(self, pairs: list[tuple[int, int]], correction: Optional[np.ndarray] = None, guided: bool = False
                 ) -> tuple[int, np.ndarray]:
        """Runs the operator on `pairs` (source slot, target slot) and appends their edges; returns how many got
        weight and the reprojections (P, M, 2) it started from. `correction`: a homography applied to the
        reprojections before the operator starts from them, which it is told are guided. A patch that lies behind
        the target camera is not measured (the operator is told it is not `visible`; its edge keeps no weight):
        under forward motion half of the older frames' patches lie there, and their mirrored reprojections often
        land inside the image."""
        if not pairs:
            return 0, np.zeros((0, self.config.patches_per_frame, 2))
        # (P, M, 2), (P, M), (P, M, 2, 2) where the operator warps its windows (before initialisation too: there the
        # flat depths predict a turn, no change of scale)
        warps = bool(getattr(self.operator, "warps_windows", False))
        guess, in_front, jacobian = self._reprojections(pairs, jacobian=warps)
        guided = guided or correction is not None
        if correction is not None:
            guess = apply_homography(correction, guess)
        src, dst = np.array(pairs).T
        hint = {"guided": True} if guided else {}  # (operators without the hints are called as before)
        if jacobian is not None:
            hint["warp"] = jacobian
        hidden = not in_front.all()
        if hidden:
            hint["visible"] = in_front
        delta, weight = self.operator.correct([self.images[a] for a in src], [self.images[b] for b in dst],
                                              self.uv[src].numpy(), guess, **hint)
        if hidden:  # whatever the operator made of them
            delta = np.where(in_front[..., None], delta, 0.0)
            weight = np.where(in_front[..., None], weight, 0.0)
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

    def _rotate_newest_from(self, first_edge: int) -> None:
        """Before initialisation, from the third frame of the start on: the new frame's pose is the previous frame's
        turned by the rotation that best fits the newest pair's matches (its edges stored from `first_edge` on;
        `two_view.relative_rotation`), so that the older frames' patches start near their matches under fast
        rotation; unchanged where the turn leaves more than `ROTATION_EXPLAINS` of the matches' median flow (forward
        motion) or no rotation fits. The second frame keeps the first one's pose: turned as well, it took a turn on
        the spot of the suite from 0.09 to 0.42 degrees of error (docs/decisions.md)."""
        M, n = self.config.patches_per_frame, self.n
        uv, target = self.uv[n - 2].numpy(), self.edge_target[first_edge : first_edge + M]
        weight = self.edge_weight[first_edge : first_edge + M, 0]
        rotation = relative_rotation(uv, target, weight, self.intrinsics.numpy())
        if rotation is None:
            return
        good = weight > 0
        turned = rotate_pixels(rotation, uv[good], self.intrinsics.numpy())
        residual = np.median(np.linalg.norm(target[good] - turned, axis=1))
        if not residual <= ROTATION_EXPLAINS * np.median(np.linalg.norm(target[good] - uv[good], axis=1)):
            return  # the flow is not mostly a turn (forward motion, parallax): DPVO's flat start
        turn = np.eye(4)
        turn[:3, :3] = rotation
        self.cam_from_world[n - 1] = torch.from_numpy(turn) @ self.cam_from_world[n - 2]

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

    def _guess_pose(self, first_edge: int) -> bool:
        """Where the homography does not fit (parallax): the new frame placed from the newest pair's weighted matches
        (its edges stored from `first_edge` on; `pose_only.place_pose`), kept where it brings `klt_pose_guided_share`
        of them within `klt_guided_fit_px` of their reprojections; the older pairs' reprojections then start from
        it. Whether it was kept."""
        M, n = self.config.patches_per_frame, self.n
        use = first_edge + np.flatnonzero(self.edge_weight[first_edge : first_edge + M, 0] > 0)
        if len(use) < 12:
            return False
        pose = self._newest_placed_from(use, self.config.newest_pose_iterations)
        if not np.isfinite(pose).all():
            return False
        source, patch = n - 2, self.edge_patch[use]
        j_from_i = pose @ inverse(self.cam_from_world[source : source + 1]).numpy()  # (1, 4, 4)
        uv = reproject_pairs(j_from_i, self.uv.numpy()[source, patch][None],
                             self.inv_depth.numpy()[source, patch][None], self.intrinsics.numpy())[0]
        residual = np.linalg.norm(uv - self.edge_target[use], axis=-1)
        if not np.mean(residual <= self.config.klt_guided_fit_px) >= self.config.klt_pose_guided_share:
            return False
        self.cam_from_world[n - 1] = torch.from_numpy(pose)
        return True

    def _remove_edges(self, keep: np.ndarray) -> None:
        """Keeps the edges where `keep` (num_edges,) is True; the others go to the archive where there is one."""
        if self.archive is not None:
            gone = ~keep
            e = self.num_edges
            self.archive.add_edges(self.edge_src[:e][gone], self.edge_patch[:e][gone], self.edge_dst[:e][gone],
                                   self.edge_target[:e][gone], self.edge_weight[:e][gone])
        count = int(keep.sum())
        for name in ("edge_src", "edge_patch", "edge_dst", "edge_target", "edge_weight"):
            array = getattr(self, name)
            array[:count] = array[: self.num_edges][keep]
        self.num_edges = count
