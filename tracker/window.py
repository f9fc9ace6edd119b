"""The tracker's sliding window: DPVO's keyframe rule, the keyframe events it sends, and frames leaving the window
(their poses kept relative to their neighbours, or final). A part of `Tracker`, over its window buffers."""

from __future__ import annotations

from typing import Optional

import numpy as np

from tracker.events import KeyframeEvent
from tracker.lie import inverse
from tracker.projective import reproject_pairs
from tracker.trajectory import Trajectory
from tracker.trajectory_io import interpolate_world_from_cam


class SlidingWindow:
    """The keyframe rule, the removal of frames from the window and the trajectory of every frame (a mixin of
    `Tracker`, over its buffers)."""

    def trajectory(self) -> Trajectory:
        """The current estimate of every frame seen so far: the window's poses, the final ones, and those kept
        relative to other frames resolved together, a dependency level at a time (a snapshot costs a few batched
        numpy calls, not a Python loop per frame: it is taken every few frames)."""
        count = len(self.timestamps)
        cam_from_world = np.empty((count, 4, 4))
        known = np.zeros(count, bool)  # resolved
        fixed = np.zeros(count, bool)  # nothing it depends on is still in the window
        settled = self._settled_cam_from_world
        current = {int(self.frame_index[s]): s for s in range(self.n)}
        window = self.cam_from_world[: self.n].numpy()
        pending = []
        for index in range(count):
            if index in settled:
                cam_from_world[index], known[index], fixed[index] = settled[index], True, True
            elif index in current:
                cam_from_world[index], known[index] = window[current[index]], True
            elif index in self.final_cam_from_world:
                cam_from_world[index], known[index], fixed[index] = self.final_cam_from_world[index], True, True
            elif index in self.relative:
                pending.append(index)
            else:  # never accepted (e.g. a sequence that ended before anything moved)
                cam_from_world[index], known[index] = self.anchor, True
        pending = np.array(pending, np.int64)
        ref = np.array([self.relative[i][0] for i in pending], np.int64)
        nxt = np.array([self.relative_next[i][0] if i in self.relative_next else i for i in pending], np.int64)
        while len(pending):
            ready = known[ref] & (known[nxt] | (nxt == pending))
            if not ready.any():
                raise RuntimeError("the tracker's relative poses depend on each other in a circle")
            index, before, after = pending[ready], ref[ready], nxt[ready]
            out = np.stack([self.relative[i][1] for i in index]) @ cam_from_world[before]
            done_fixed = fixed[before].copy()
            blend = after != index
            if blend.any():
                rows = np.flatnonzero(blend)
                rel_next = np.stack([self.relative_next[i][1] for i in index[rows]])
                fraction = np.array([self.relative_next[i][2] for i in index[rows]])
                out[rows] = np.linalg.inv(interpolate_world_from_cam(
                    np.linalg.inv(out[rows]), np.linalg.inv(rel_next @ cam_from_world[after[rows]]), fraction))
                done_fixed[rows] &= fixed[after[rows]]
            cam_from_world[index], known[index], fixed[index] = out, True, done_fixed
            for i in index[done_fixed]:
                settled[int(i)] = cam_from_world[i].copy()
            pending, ref, nxt = pending[~ready], ref[~ready], nxt[~ready]
        poses = np.linalg.inv(cam_from_world) if count else np.zeros((0, 4, 4))
        positions = np.arange(count)
        return Trajectory(
            timestamps=np.array(self.timestamps),
            world_from_cam=poses,
            keyframe=np.isin(positions, list(self.keyframes | set(current))),
            lost=np.isin(positions, list(self.lost)),
            segment=np.searchsorted(np.array(self.segment_starts, np.int64), positions, side="right") - 1,
        )

    def _flow_magnitude(self, i: int, j: int) -> float:
        """DPVO's motion magnitude from slot i to j: half full flow, half translation-only flow, at 1/4 resolution."""
        uv = self.uv[i].numpy()
        j_from_i = (self.cam_from_world[j] @ inverse(self.cam_from_world[i][None])[0]).numpy()
        t_only = np.eye(4)
        t_only[:3, 3] = j_from_i[:3, 3]
        full, trans = reproject_pairs(np.stack([j_from_i, t_only]), np.stack([uv, uv]),
                                      np.stack([self.inv_depth[i].numpy()] * 2), self.intrinsics.numpy())
        flow = 0.5 * np.linalg.norm(full - uv, axis=-1) + 0.5 * np.linalg.norm(trans - uv, axis=-1)
        return float(flow[np.isfinite(flow)].mean()) * 0.25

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
        if self.archive is not None:
            self.archive.add_patches(index, self.uv[slot].numpy(), self.inv_depth[slot].numpy())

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
