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
            segment=np.searchsorted(np.array(self.segment_starts, np.int64), np.arange(count), side="right") - 1,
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
