"""The keyframe store: the one owner of the keyframes that mapping trains on.

Fixed capacity (nerfstudio sizes the appearance embedding and the camera optimizer once), slots filled in arrival
order, thread-safe: the dense-geometry thread inserts keyframes and overwrites the poses that the tracker's window
still optimises while the trainer samples rays from the active slots. Without a trainer (`pixels=False`: the front
end alone, whose keyframes live in their files) it holds no image or prior, only each keyframe's pose and patches,
so that its memory does not grow with the frames' size times the keyframes."""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from typing import Optional, Sequence

import numpy as np
import torch
from jaxtyping import Bool, Float, Int

from nerfvo_method.dense.priors import DensePrior
from tracker.keyframe import NO_IMAGE, Keyframe


@dataclass(frozen=True)
class RaySample:
    """Pixels drawn from the active keyframes."""

    slot: Int[torch.Tensor, "R"]
    y: Int[torch.Tensor, "R"]
    x: Int[torch.Tensor, "R"]
    rgb: Float[torch.Tensor, "R 3"]
    """in [0, 1]"""
    depth: Float[torch.Tensor, "R"]
    """prior z-depth in tracker units (0: none)"""
    depth_mask: Bool[torch.Tensor, "R"]
    normal_cam: Float[torch.Tensor, "R 3"]
    """prior unit normals in the camera frame (OpenCV axes)"""
    normal_mask: Bool[torch.Tensor, "R"]

    def normals_first(self) -> "RaySample":
        """The same rays, those with a confident prior normal first (each group in its drawn order)."""
        order = torch.argsort((~self.normal_mask).to(torch.uint8), stable=True)
        return RaySample(**{name: getattr(self, name)[order] for name in self.__dataclass_fields__})


class StoreClosed(RuntimeError):
    """Raised to a waiting reader when the producer failed."""


class KeyframeStore:
    """Preallocated buffers for `capacity` keyframes of one image size (untouched slots cost no memory); with
    `pixels=False` none: the images and priors are left to the keyframes' files."""

    def __init__(self, capacity: int, height: int, width: int, pixels: bool = True):
        if capacity < 1:
            raise ValueError(f"a keyframe store needs a capacity of at least 1, got {capacity}")
        self.capacity, self.height, self.width = capacity, height, width
        self.pixels = pixels
        """False: no image or prior is held (`sample`, `image` and `prior` refuse)."""
        n = capacity if pixels else 0
        self.images = torch.empty((n, height, width, 3), dtype=torch.uint8)
        self.depth = torch.empty((n, height, width), dtype=torch.float32)
        self.depth_mask = torch.empty((n, height, width), dtype=torch.bool)
        self.normal_cam = torch.empty((n, height, width, 3), dtype=torch.float16)
        self.normal_mask = torch.empty((n, height, width), dtype=torch.bool)
        self.world_from_cam = np.full((capacity, 4, 4), np.nan)
        self.frame_index = np.full(capacity, -1, np.int64)
        self.timestamps = np.full(capacity, np.nan)
        self.in_window = np.zeros(capacity, bool)
        self.keyframes: list[Keyframe] = []
        """What each slot was inserted with, its image a view of the buffer (`NO_IMAGE` without pixels) and its
        prior left in the buffers (so that nothing is held twice)."""
        self.pose_version = 0
        """Incremented whenever a pose changes (readers re-sync their cameras when it moves)."""
        self.finished = False
        """True once the producer has inserted its last keyframe."""
        self._count = 0
        self._slot_of: dict[int, int] = {}
        self._error: Optional[BaseException] = None
        self._changed = threading.Condition()

    # ---- producer side -------------------------------------------------------------------------------------------

    def insert(self, keyframe: Keyframe, in_window: bool = True) -> int:
        """Adds a keyframe in the next slot and returns the slot."""
        h, w = keyframe.image.shape[:2]
        if (h, w) != (self.height, self.width):
            raise ValueError(f"keyframe {keyframe.frame_index}: image {w}x{h}, the store holds "
                             f"{self.width}x{self.height}")
        with self._changed:
            if keyframe.frame_index in self._slot_of:
                raise ValueError(f"keyframe {keyframe.frame_index} is already in the store")
            slot = self._count
            if slot >= self.capacity:
                raise ValueError(f"the keyframe store is full ({self.capacity} keyframes)")
            if self.pixels:
                self.images[slot] = torch.from_numpy(np.ascontiguousarray(keyframe.image))
                self._write_prior(slot, keyframe.prior)
            self.world_from_cam[slot] = keyframe.world_from_cam
            self.frame_index[slot] = keyframe.frame_index
            self.timestamps[slot] = keyframe.timestamp
            self.in_window[slot] = in_window
            self.keyframes.append(replace(keyframe, image=self.images[slot].numpy() if self.pixels else NO_IMAGE,
                                          prior=None))
            self._slot_of[keyframe.frame_index] = slot
            self._count = slot + 1
            self.pose_version += 1
            self._changed.notify_all()
        return slot

    def update_window(self, frame_indices: Sequence[int], world_from_cam: np.ndarray) -> int:
        """The tracker's current window: these keyframes take its poses (those not inserted yet are skipped) and
        every other keyframe has left the window (keeps its refined pose from now on). Returns how many changed."""
        with self._changed:
            window = np.zeros(self.capacity, bool)
            changed = 0
            for index, pose in zip(frame_indices, world_from_cam):
                slot = self._slot_of.get(int(index))
                if slot is None:
                    continue
                window[slot] = True
                if not np.array_equal(self.world_from_cam[slot], pose):
                    self.world_from_cam[slot] = pose
                    changed += 1
            self.in_window[:] = window
            if changed:
                self.pose_version += 1
            self._changed.notify_all()
        return changed

    def rescale_prior_depth(self, frame_index: int, factor: float, patch_depth: np.ndarray) -> bool:
        """Multiplies a keyframe's prior depth by `factor` (the tracker moved its patch depths, now `patch_depth`;
        without pixels only the latter is recorded); False where the keyframe is not in the store."""
        with self._changed:
            slot = self._slot_of.get(int(frame_index))
            if slot is None:
                return False
            if self.pixels:
                self.depth[slot] *= factor
            self.keyframes[slot] = replace(self.keyframes[slot], patch_depth=np.asarray(patch_depth).copy())
            self._changed.notify_all()
        return True

    def replace_prior(self, frame_index: int, prior: DensePrior, patch_depth: np.ndarray) -> bool:
        """Puts a keyframe's prior computed again (standing on `patch_depth`) in place of its old one (without pixels
        only the latter is recorded); False where the keyframe is not in the store."""
        with self._changed:
            slot = self._slot_of.get(int(frame_index))
            if slot is None:
                return False
            if self.pixels:
                self._write_prior(slot, prior)
            self.keyframes[slot] = replace(self.keyframes[slot], patch_depth=np.asarray(patch_depth).copy())
            self._changed.notify_all()
        return True

    def _write_prior(self, slot: int, prior: Optional[DensePrior]) -> None:
        """Fills a slot's prior buffers (no prior: nothing confident); the caller holds the lock."""
        if prior is None:
            self.depth[slot] = 0
            self.depth_mask[slot] = False
            self.normal_cam[slot] = 0
            self.normal_mask[slot] = False
            return
        self.depth[slot] = torch.from_numpy(np.asarray(prior.depth, np.float32))
        self.depth_mask[slot] = torch.from_numpy(np.asarray(prior.depth_confidence, bool) & (prior.depth > 0))
        self.normal_cam[slot] = torch.from_numpy(np.nan_to_num(prior.normal).astype(np.float16))
        self.normal_mask[slot] = torch.from_numpy(np.asarray(prior.normal_confidence, bool))

    def prior(self, slot: int) -> DensePrior:
        """A copy of a slot's current prior, from the buffers."""
        self._need_pixels()
        with self._changed:
            return DensePrior(
                depth=self.depth[slot].numpy().copy(), depth_confidence=self.depth_mask[slot].numpy().copy(),
                normal=self.normal_cam[slot].float().numpy(), normal_confidence=self.normal_mask[slot].numpy().copy(),
            )

    def finish(self) -> None:
        """The producer is done: no keyframe is in the tracker's window any more."""
        with self._changed:
            self.finished = True
            self.in_window[:] = False
            self.pose_version += 1
            self._changed.notify_all()

    def fail(self, error: BaseException) -> None:
        """The producer died: readers waiting for keyframes get `StoreClosed` from `error`."""
        with self._changed:
            self._error = error
            self._changed.notify_all()

    # ---- reader side ---------------------------------------------------------------------------------------------

    @property
    def count(self) -> int:
        """Number of active keyframes (slots 0 .. count - 1)."""
        return self._count

    def slot_of(self, frame_index: int) -> Optional[int]:
        return self._slot_of.get(int(frame_index))

    def raise_if_failed(self) -> None:
        if self._error is not None:
            raise StoreClosed(str(self._error)) from self._error

    def wait_for(self, count: int, timeout: Optional[float] = None) -> bool:
        """Blocks until `count` keyframes are in (or the producer finished with fewer, or failed)."""
        with self._changed:
            self._changed.wait_for(lambda: self._count >= count or self.finished or self._error is not None, timeout)
            self.raise_if_failed()
            return self._count >= count

    def poses(self) -> tuple[np.ndarray, np.ndarray, int]:
        """(K, 4, 4) the active keyframes' poses, (K,) whether each is in the tracker's window, and the version."""
        with self._changed:
            k = self._count
            return self.world_from_cam[:k].copy(), self.in_window[:k].copy(), self.pose_version

    def sample(self, num_rays: int, generator: torch.Generator, slots: Optional[torch.Tensor] = None) -> RaySample:
        """Pixels drawn uniformly from the active keyframes (or from the given slots)."""
        self._need_pixels()
        with self._changed:
            self.raise_if_failed()
            if self._count == 0:
                raise RuntimeError("no keyframes to sample rays from yet")
            if slots is None:
                slot = torch.randint(self._count, (num_rays,), generator=generator)
            else:
                slot = slots[torch.randint(len(slots), (num_rays,), generator=generator)]
            y = torch.randint(self.height, (num_rays,), generator=generator)
            x = torch.randint(self.width, (num_rays,), generator=generator)
            return RaySample(
                slot=slot, y=y, x=x,
                rgb=self.images[slot, y, x].float() / 255.0,
                depth=self.depth[slot, y, x].clone(),
                depth_mask=self.depth_mask[slot, y, x].clone(),
                normal_cam=self.normal_cam[slot, y, x].float(),
                normal_mask=self.normal_mask[slot, y, x].clone(),
            )

    def image(self, slot: int) -> torch.Tensor:
        """(H, W, 3) float image of a slot, in [0, 1]."""
        self._need_pixels()
        if not 0 <= slot < self._count:
            raise IndexError(f"slot {slot} is not active ({self._count} keyframes)")
        return self.images[slot].float() / 255.0

    def _need_pixels(self) -> None:
        if not self.pixels:
            raise RuntimeError("this keyframe store holds no pixels (the front end without a trainer: they are in "
                               "the keyframes' files)")
