"""Every frame's refined pose from the refined keyframes: each frame rides on its nearest keyframe."""

from __future__ import annotations

import numpy as np
from jaxtyping import Float, Int


def place_frames(
    tracked_world_from_cam: Float[np.ndarray, "N 4 4"],
    keyframes: Int[np.ndarray, "K"],
    refined_keyframes_world_from_cam: Float[np.ndarray, "K 4 4"],
) -> Float[np.ndarray, "N 4 4"]:
    """Frame i, nearest (in stream position) to keyframe k, gets refined(k) @ tracked(k)^-1 @ tracked(i): its tracked
    pose relative to that keyframe, on top of the keyframe's refined pose. Keyframes get their refined pose."""
    keyframes = np.asarray(keyframes, np.int64)
    if len(keyframes) == 0:
        raise ValueError("no keyframes to place the frames on")
    order = np.argsort(keyframes)
    keyframes, refined = keyframes[order], np.asarray(refined_keyframes_world_from_cam)[order]
    frames = np.arange(len(tracked_world_from_cam))
    right = np.clip(np.searchsorted(keyframes, frames), 0, len(keyframes) - 1)
    left = np.clip(right - 1, 0, len(keyframes) - 1)
    nearest = np.where(np.abs(keyframes[left] - frames) <= np.abs(keyframes[right] - frames), left, right)
    anchor = keyframes[nearest]
    correction = refined[nearest] @ np.linalg.inv(tracked_world_from_cam[anchor])  # (N, 4, 4)
    return correction @ tracked_world_from_cam
