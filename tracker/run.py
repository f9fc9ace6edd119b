"""Tracking a whole frame stream, with the trajectory so far kept on disk (shared by `nerfvo-track` and the mapper)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from rich.progress import Progress

from tracker.config import TrackerConfig
from tracker.signals import signal_name, stop_signals_as_request
from tracker.tracker import Event, Tracker
from tracker.trajectory import Trajectory
from tracker.trajectory_io import write_tum

LOGGER = logging.getLogger(__name__)

SAVE_EVERY = 50
"""Frames between rewrites of the trajectory so far (so that nothing computed is lost)..."""
SAVE_SECONDS = 2.0
"""... or seconds, whichever comes first."""


@dataclass(frozen=True)
class TrackingRun:
    trajectory: Trajectory
    seconds: float
    """Wall time of tracking, frame decoding included."""
    failed: Optional[str]
    """Why tracking stopped before the end (a frame that could not be read), or None."""
    interrupted: Optional[int] = None
    """The signal (SIGINT, SIGTERM, SIGHUP) that stopped tracking early, or None."""
    skipped: tuple[int, ...] = ()
    """Positions of the frames that could not be read and were skipped (`FrameStream.skip_bad_frames`)."""


def tracker_for(stream, config: TrackerConfig) -> Tracker:
    """A tracker for `stream` (a `dataparsers.stream.FrameStream`), with its intrinsics."""
    return Tracker(config, stream.intrinsics.as_array())


def track_stream(stream, config: TrackerConfig, out: Path, on_events: Optional[Callable[[list[Event]], None]] = None,
                 console=None) -> TrackingRun:
    """Tracks `stream` (a `dataparsers.stream.FrameStream`) in order, rewriting `out` (TUM) every SAVE_EVERY frames or
    SAVE_SECONDS and at the end. A frame that cannot be read stops tracking there, and so do Ctrl-C, SIGTERM and
    SIGHUP: what was tracked is written and the reason returned in `failed` (and `interrupted`)."""
    from dataparsers.stream import DataError

    tracker = tracker_for(stream, config)
    emit = on_events or (lambda events: None)
    start = time.perf_counter()
    failed: Optional[str] = None
    skipped: list[int] = []
    saved = time.perf_counter()
    with Progress(console=console, transient=True) as progress, stop_signals_as_request() as stop:
        task = progress.add_task("tracking", total=len(stream))
        for i, record in enumerate(stream.records):
            if stop.signum is not None:  # checked between frames: the tracker's state stays whole
                failed = f"interrupted by {signal_name(stop.signum)} after {i} frames"
                break
            try:
                image = stream.image_or_skip(i)
            except DataError as err:
                failed = str(err)
                break
            if image is None:
                skipped.append(i)
                emit(tracker.skip(record.timestamp))
            else:
                emit(tracker(record.timestamp, image))
            progress.update(task, completed=i + 1)
            if tracker.gave_up:
                failed = tracker.initialisation_failure()
                break
            if (i + 1) % SAVE_EVERY == 0 or time.perf_counter() - saved > SAVE_SECONDS:
                partial = tracker.trajectory()
                write_tum(out, partial.timestamps, partial.world_from_cam, partial.lost, partial.segment)
                saved = time.perf_counter()
    trajectory, last = tracker.terminate()
    emit(last)
    if failed is None and tracker.initialisations == 0:
        failed = f"{tracker.initialisation_failure()}; every pose is the first frame's"
    if skipped:
        LOGGER.warning("%d frames could not be read and were skipped (marked lost): positions %s", len(skipped),
                       ", ".join(map(str, skipped)))
    seconds = time.perf_counter() - start
    write_tum(out, trajectory.timestamps, trajectory.world_from_cam, trajectory.lost, trajectory.segment)
    return TrackingRun(trajectory, seconds, failed, stop.signum, tuple(skipped))
