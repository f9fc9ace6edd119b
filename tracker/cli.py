"""`nerfvo-track DATA --out traj.txt`: tracking alone, on any sequence the dataparsers read."""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import tyro
from rich.console import Console
from rich.logging import RichHandler

from dataparsers.selection import FrameSelection
from tracker.config import TrackerConfig
from tracker.run import track_stream
from tracker.signals import exit_code
from tracker.trajectory import Trajectory
from tracker.trajectory_error import ATE, ate
from tracker.trajectory_plot import trajectory_top_view

CONSOLE = Console()


@dataclass
class TrackArgs:
    """Runs the sparse patch visual odometry on a sequence and writes its trajectory in the TUM format."""

    data: tyro.conf.Positional[Path]
    """Sequence folder or video (any layout the project reads; a plain folder needs calib.txt: fx fy cx cy [k1 k2 p1 p2 [k3]])."""
    out: Path = Path("traj.txt")
    """Trajectory file (TUM: timestamp tx ty tz qx qy qz qw, camera-to-world)."""
    plot: Optional[Path] = None
    """Draw the trajectory (top view), against ground truth where the data has it, to this image."""
    gt: bool = False
    """Print the ATE RMSE (Sim(3)-aligned, evo) against the sequence's ground truth."""
    frames: tyro.conf.OmitArgPrefixes[FrameSelection] = field(default_factory=FrameSelection)
    """Which frames are read (--format, --calibration, --start, --end, --stride, --resize)."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """The tracker's settings."""


def plot_trajectory(path: Path, trajectory: Trajectory, gt_world_from_cam: Optional[np.ndarray],
                    error: Optional[ATE]) -> None:
    """Top view, carried onto the ground truth by the ATE's Sim(3) alignment where it is given."""
    est = trajectory.world_from_cam[:, :3, 3]
    if gt_world_from_cam is None or error is None:
        trajectory_top_view(path, None, {"nerfvo-track": est})
        return
    valid = np.all(np.isfinite(gt_world_from_cam.reshape(len(gt_world_from_cam), -1)), axis=1)
    trajectory_top_view(path, gt_world_from_cam[valid, :3, 3], {"nerfvo-track": error.alignment.points(est[valid])})


def main(args: TrackArgs) -> int:
    from dataparsers.stream import DataError

    try:
        stream = args.frames.open_stream(args.data)
    except DataError as err:
        print(f"nerfvo-track: {err}", file=sys.stderr)
        return 2
    if len(stream) < args.tracker.init_frames:
        print(
            f"nerfvo-track: {args.data}: {len(stream)} frames, fewer than the {args.tracker.init_frames} "
            "that initialisation needs", file=sys.stderr,
        )
        return 2
    run = track_stream(stream, args.tracker, args.out, console=CONSOLE)
    trajectory, elapsed, failed = run.trajectory, run.seconds, run.failed
    count = len(trajectory.timestamps)
    CONSOLE.print(
        f"tracked {count} frames in {elapsed:.1f} s ({count / max(elapsed, 1e-9):.1f} fps), "
        f"{int(trajectory.keyframe.sum())} keyframes, {int(trajectory.lost.sum())} lost"
        + (f" ({len(run.skipped)} unreadable, skipped)" if run.skipped else "") + f"; wrote {args.out}"
    )
    starts = trajectory.reinitialised()
    if len(starts):
        CONSOLE.print(f"[yellow]re-initialised after a loss at frame {', '.join(map(str, starts))}: the "
                      f"{len(starts) + 1} segments are not joined (each has its own origin and scale; the TUM file "
                      "lists where they start)")
    if failed is not None:
        print(f"nerfvo-track: {failed} ({count} poses written to {args.out})", file=sys.stderr)
        return exit_code(run.interrupted) if run.interrupted is not None else 2
    gt = stream.gt_poses()[:count] if stream.has_gt_poses else None
    error = ate(trajectory.world_from_cam, gt) if gt is not None and (args.gt or args.plot) else None
    if args.gt:
        if error is None:
            CONSOLE.print(f"[yellow]{args.data}: no ground truth, no ATE")
        else:
            CONSOLE.print(f"ATE RMSE (Sim(3)-aligned): {error.rmse:.4f} m")
    if args.plot is not None:
        plot_trajectory(args.plot, trajectory, gt, error)
        CONSOLE.print(f"plot: {args.plot}")
    return 0


def entrypoint() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s", handlers=[RichHandler(console=CONSOLE)])
    raise SystemExit(main(tyro.cli(TrackArgs)))
