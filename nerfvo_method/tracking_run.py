"""Runs the tracker over a frame stream for the mapper and keeps its results in the run directory.

The run directory holds `trajectory_tracking.txt` (TUM, every frame), `keyframes.txt` (stream positions of the
keyframes, with the median patch depth of each) and `keyframe_patches/NNNNNN.txt` (u v depth of each patch);
loading a finished run reads them back instead of tracking again."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from dataparsers.stream import DataError, FrameStream
from tracker.config import TrackerConfig
from tracker.events import KeyframeEvent
from tracker.run import track_stream


@dataclass(frozen=True)
class TrackingResult:
    world_from_cam: np.ndarray
    """(N, 4, 4) every frame's camera-to-world (OpenCV axes) in the tracker's world"""
    keyframes: np.ndarray
    """(K,) stream positions of the keyframes"""
    keyframe_median_depth: np.ndarray
    """(K,) median patch depth of each keyframe (tracker units)"""
    patches: dict
    """stream position -> (uv (M, 2), depth (M,)) of each keyframe's patches when it was secured"""
    fps: float


def _write_keyframes(path: Path, keyframes: np.ndarray, depth: np.ndarray) -> None:
    lines = ["# stream_position median_patch_depth"] + [f"{k} {d:.6f}" for k, d in zip(keyframes, depth)]
    path.write_text("\n".join(lines) + "\n")


def track_for_mapping(stream: FrameStream, config: TrackerConfig, run_dir: Path, console=None) -> TrackingResult:
    """Tracks every frame (the trajectory so far is rewritten every 50 frames) and keeps the keyframes' patches."""
    run_dir.mkdir(parents=True, exist_ok=True)
    patches: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def take(events) -> None:
        for event in events:
            if isinstance(event, KeyframeEvent):
                patches[event.frame_index] = (event.patch_uv, event.patch_depth)

    run = track_stream(stream, config, run_dir / "trajectory_tracking.txt", take, console)
    if run.failed is not None:
        raise DataError(f"{run.failed} (the poses before it are in {run_dir / 'trajectory_tracking.txt'})")
    trajectory = run.trajectory
    fps = len(stream) / run.seconds
    keyframes = np.array(sorted(k for k in patches if trajectory.keyframe[k]), np.int64)
    median_depth = np.array([float(np.median(patches[k][1])) for k in keyframes])
    _write_keyframes(run_dir / "keyframes.txt", keyframes, median_depth)
    summary = {"tracking_frames": len(stream), "tracking_seconds": run.seconds, "tracking_fps": fps,
               "keyframes": len(keyframes)}
    (run_dir / "runtime_tracking.json").write_text(json.dumps(summary, indent=2) + "\n")
    folder = run_dir / "keyframe_patches"
    folder.mkdir(exist_ok=True)
    for k in keyframes:
        uv, d = patches[k]
        np.savetxt(folder / f"{k:06d}.txt", np.c_[uv, d], fmt="%.6f", header="u v depth")
    kept = {int(k): patches[k] for k in keyframes}
    return TrackingResult(trajectory.world_from_cam, keyframes, median_depth, kept, fps)


def load_tracking(run_dir: Path, count: int) -> TrackingResult:
    """Reads a finished run's tracking results (for ns-viewer / ns-export)."""
    from scipy.spatial.transform import Rotation

    rows = np.loadtxt(run_dir / "trajectory_tracking.txt", comments="#", ndmin=2)
    if len(rows) != count:
        raise ValueError(f"{run_dir / 'trajectory_tracking.txt'}: {len(rows)} poses for {count} frames")
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(rows[:, 4:8]).as_matrix()
    poses[:, :3, 3] = rows[:, 1:4]
    kf = np.loadtxt(run_dir / "keyframes.txt", comments="#", ndmin=2)
    keyframes = kf[:, 0].astype(np.int64)
    patches = {}
    for k in keyframes:
        rows = np.loadtxt(run_dir / "keyframe_patches" / f"{k:06d}.txt", ndmin=2)
        patches[int(k)] = (rows[:, :2], rows[:, 2])
    return TrackingResult(poses, keyframes, kf[:, 1], patches, float("nan"))
