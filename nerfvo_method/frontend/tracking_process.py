"""The tracker in its own process: its many small tensor operations do not wait on the trainer's interpreter lock.

`run_tracker` is the child's whole life: it reads the frames (as fast as it can or at a camera's rate), tracks them
and puts typed messages on a queue: the tracker's events, `TrajectorySnapshot`s every PUBLISH_EVERY frames and at the
end, and `TrackingFailed` if something stops it. Ctrl-C, SIGTERM and SIGHUP are the parent's to handle (the child
ignores them and stops when the parent sets `stop`). A parent killed without stopping it (SIGKILL) is noticed by the
child, which then exits instead of tracking on, or waiting forever on a full queue that nobody reads."""

from __future__ import annotations

import gc
import logging
import os
import queue
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from tracker.config import TrackerConfig
from tracker.trajectory import Trajectory

PUBLISH_EVERY = 10
"""Frames between trajectory snapshots (what the viewer and the checkpoints see)."""
SAVE_EVERY = 50
"""Frames between rewrites of `trajectory_tracking.txt`."""


@dataclass(frozen=True)
class TrajectorySnapshot:
    trajectory: Trajectory
    """Every frame tracked so far."""
    seconds: float
    """Since tracking started."""
    save: bool
    """Whether the parent should rewrite trajectory_tracking.txt with it."""
    final: bool = False
    """The tracker has terminated: this is the finished trajectory."""


@dataclass(frozen=True)
class TrackingFailed:
    message: str
    """Names the frame or file and the problem."""


@dataclass
class TrackerProcess:
    """The tracker's process and its two channels, started by `start_tracker_process`."""

    process: object
    """The `multiprocessing.Process` (spawned)."""
    messages: object
    """Its bounded queue of events, `TrajectorySnapshot`s and `TrackingFailed`."""
    stop: object
    """The event that asks it to stop after the frame in hand."""


def check_length(stream, config: TrackerConfig) -> None:
    """A `DataError` where `stream` has fewer frames than the tracker initialises from."""
    from dataparsers.stream import DataError

    if len(stream) < config.init_frames:
        raise DataError(f"{stream.root}: {len(stream)} frames, fewer than the tracker needs ({config.init_frames})")


def start_tracker_process(stream, config: TrackerConfig, run_dir: Path, fps: Optional[float]) -> TrackerProcess:
    """Spawns `run_tracker` on `stream` (a `FrameStream`; its open handles stay here). It imports only the standard
    library, so a caller may start the tracker before its own heavier imports and overlap the two start-ups."""
    import multiprocessing as mp
    from dataclasses import replace

    context = mp.get_context("spawn")  # no fork of a process that holds torch's threads
    messages = context.Queue(maxsize=64)
    stop = context.Event()
    stream = replace(stream, _video=None, _undistort_maps=None)  # no open handles across processes
    process = context.Process(target=run_tracker, name="nerfvo-tracker",
                              args=(stream, config, Path(run_dir), fps, messages, stop), daemon=True)
    process.start()
    return TrackerProcess(process, messages, stop)


class ParentGone(Exception):
    """The process that started the tracker has died."""


def sender(out, parent: int, poll_seconds: float = 1.0):
    """`put(item)` onto the bounded queue `out`, which raises ParentGone instead of blocking on a full queue once the
    process `parent` is no longer this process's parent (it died; the child was re-parented)."""

    def put(item) -> None:
        while True:
            try:
                out.put(item, timeout=poll_seconds)
                return
            except queue.Full:
                if os.getppid() != parent:
                    raise ParentGone from None

    return put


def run_tracker(stream, config: TrackerConfig, run_dir: Path, fps: Optional[float], out, stop) -> None:
    """Tracks `stream` (a `FrameStream` without open video handles) and reports on `out` (a multiprocessing queue)."""
    for stop_signal in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # the parent's to handle: it stops us
        signal.signal(stop_signal, signal.SIG_IGN)
    from nerfvo_method.frontend.run_log import log_to_run_dir

    log_to_run_dir(run_dir)
    try:
        _track(stream, config, run_dir, fps, out, stop, parent=os.getppid())
    except ParentGone:
        out.cancel_join_thread()  # nothing will read what is buffered: do not wait for it at exit


def _track(stream, config: TrackerConfig, run_dir: Path, fps: Optional[float], out, stop, parent: int) -> None:
    from dataparsers.stream import DataError
    from tracker.run import tracker_for

    put = sender(out, parent)  # (the tracker keeps torch and numpy's BLAS on one thread here: tracker.threads)
    tracker = tracker_for(stream, config)
    gc.freeze()  # what the imports made (torch's modules) lives as long as the process: not walked by each collection
    start = time.perf_counter()
    logging.getLogger("nerfvo.tracking").info("tracking %d frames of %s", len(stream), stream.root)

    def snapshot(save: bool, final: bool = False, trajectory: Optional[Trajectory] = None) -> None:
        put(TrajectorySnapshot(trajectory or tracker.trajectory(), time.perf_counter() - start, save, final))

    try:
        for i, record in enumerate(stream.records):
            if stop.is_set():
                break
            if os.getppid() != parent:
                raise ParentGone  # nobody will read what we track
            if fps:
                delay = start + i / fps - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            try:
                image = stream.image_or_skip(i)
            except DataError as err:
                raise DataError(f"{err} (the poses before it are in {Path(run_dir) / 'trajectory_tracking.txt'})") \
                    from None
            for event in tracker(record.timestamp, image) if image is not None else tracker.skip(record.timestamp):
                put(event)
            if tracker.gave_up:
                raise DataError(f"{stream.root}: {tracker.initialisation_failure()}")
            if (i + 1) % PUBLISH_EVERY == 0:
                snapshot(save=(i + 1) % SAVE_EVERY == 0)
        trajectory, last = tracker.terminate()
        for event in last:
            put(event)
        snapshot(save=True, final=True, trajectory=trajectory)
    except ParentGone:
        raise
    except BaseException as err:  # noqa: BLE001 - everything reaches the parent as a message
        if tracker.timestamps:
            try:
                _keep_what_was_tracked(tracker, put, snapshot, finish=isinstance(err, DataError))
            except ParentGone:
                raise
            except Exception:  # noqa: BLE001 - the failure itself is what must be reported
                pass
        put(TrackingFailed(str(err) or type(err).__name__))


def _keep_what_was_tracked(tracker, put, snapshot, finish: bool) -> None:
    """Before a failure is reported: the trajectory so far, saved. `finish` (bad input, not a fault of the tracker):
    the window is optimised and its keyframes sent first, as at the end of a stream, so that they get their priors
    too."""
    if finish and tracker.initialized:
        trajectory, last = tracker.terminate()
        for event in last:
            put(event)
        snapshot(save=True, trajectory=trajectory)
    else:
        snapshot(save=True)
