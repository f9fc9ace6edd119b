"""Every frame's refined pose from the refined keyframes: each frame rides on the keyframes on either side of it."""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int

from tracker.trajectory_io import interpolate_world_from_cam


def place_frames(
    tracked_world_from_cam: Float[np.ndarray, "N 4 4"],
    keyframes: Int[np.ndarray, "K"],
    refined_keyframes_world_from_cam: Float[np.ndarray, "K 4 4"],
) -> Float[np.ndarray, "N 4 4"]:
    """Frame i between keyframes k0 < i < k1 gets its tracked pose relative to each, on top of that keyframe's refined
    pose: refined(k) @ tracked(k)^-1 @ tracked(i), the two interpolated by (i - k0) / (k1 - k0) (rotation slerp,
    centre lerp), so that the refined trajectory has no step where the nearest keyframe changes. Frames before the
    first or after the last keyframe ride on that keyframe alone; keyframes get their refined pose."""
    keyframes = np.asarray(keyframes, np.int64)
    if len(keyframes) == 0:
        raise ValueError("no keyframes to place the frames on")
    order = np.argsort(keyframes)
    keyframes, refined = keyframes[order], np.asarray(refined_keyframes_world_from_cam)[order]
    tracked = np.asarray(tracked_world_from_cam)
    frames = np.arange(len(tracked))
    at_or_before = np.searchsorted(keyframes, frames, side="right") - 1  # -1 before the first keyframe
    left = np.clip(at_or_before, 0, len(keyframes) - 1)
    right = np.clip(at_or_before + 1, 0, len(keyframes) - 1)  # == left before the first and from the last on
    span = keyframes[right] - keyframes[left]
    fraction = np.where(span > 0, (frames - keyframes[left]) / np.maximum(span, 1), 0.0).clip(0.0, 1.0)

    def ride(k: np.ndarray) -> np.ndarray:
        return refined[k] @ np.linalg.inv(tracked[keyframes[k]]) @ tracked  # (N, 4, 4)

    return interpolate_world_from_cam(ride(left), ride(right), fraction)
