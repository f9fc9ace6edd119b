"""The front end without a trainer: the tracker's process and the dense stage run over a whole stream into a run
folder, as `ns-train nerfvo` runs them (the same `Frontend`, so the same keyframe files, trajectory and log), but
without importing nerfstudio, whose import costs several seconds: what `nerfvo-process --refine 0` needs.

    RUN/keyframes/, keyframes.txt, keyframes_index.txt   each keyframe, its prior and pose (`KeyframeWriter`)
    RUN/trajectory_tracking.txt, runtime_tracking.json   every frame's pose, the tracking figures (the relay)
    RUN/nerfvo.log
"""

from __future__ import annotations

import gc
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from dataparsers.stream import FrameStream
from nerfvo_method.dense.stage import DenseStageConfig, make_dense_stage
from tracker.config import TrackerConfig

LOGGER = logging.getLogger("nerfvo")
MIN_KEYFRAMES = 3
"""Fewer keyframes than this at the end of the stream is a failure (as for mapping: a static camera, or frames
without texture)."""


@dataclass(frozen=True)
class FrontendRun:
    """How a front-end run ended."""

    keyframes: int
    finished: bool
    """The tracker reached the end of the stream and every keyframe has its prior."""
    failure: Optional[str] = None
    """What stopped it early (names the frame or file), or None."""
    signum: Optional[int] = None
    """The stop signal (SIGINT, SIGTERM, SIGHUP) that ended it early, or None."""
    world_from_cam: Optional[np.ndarray] = None
    """(K, 4, 4) the keyframes' final poses (OpenCV axes), where it finished with keyframes."""
    median_patch_depth: float = 1.0
    """The keyframes' median patch depth (the scene's extent, for the scene transform)."""


def run_frontend(stream: FrameStream, tracker: TrackerConfig, dense: DenseStageConfig, run_dir: Path,
                 console=None) -> FrontendRun:
    """Tracks `stream` and computes its keyframes' priors into `run_dir`, with a progress bar on `console`. A tracking
    failure or a stop signal ends it early; what was computed stays in `run_dir` and the result says why."""
    from nerfvo_method.frontend.run_log import log_to_run_dir, stop_logging
    from nerfvo_method.frontend.tracking_process import check_length, start_tracker_process

    check_length(stream, tracker)
    stage = make_dense_stage(dense, stream, fixed_poses=False)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    handler = log_to_run_dir(run_dir)
    LOGGER.info("nerfvo: tracking %d frames of %s into %s", len(stream), stream.root, run_dir)
    # The tracker's process first: its start-up (torch, the tracker) overlaps this one's imports below.
    started = start_tracker_process(stream, tracker, run_dir, None)
    from nerfvo_method.frontend.keyframe_store import KeyframeStore
    from nerfvo_method.frontend.relay import Frontend, median_patch_depth
    from tracker.signals import stop_signals_as_request

    # What the imports made (torch's modules) lives as long as the process: frozen, Python's collections and its
    # clean-up at exit do not walk it (0.6 s of a 10 s run at exit here).
    gc.freeze()
    # no trainer samples its pixels: the keyframes' images and priors are in their files
    store = KeyframeStore(len(stream), stream.intrinsics.height, stream.intrinsics.width, pixels=False)
    frontend = Frontend(stream, tracker, stage, store, run_dir, started=started)
    signum = None
    try:
        columns = (TextColumn("tracking"), BarColumn(), TextColumn("{task.completed}/{task.total} frames, "
                   "{task.fields[fps]:.1f} fps, {task.fields[keyframes]} keyframes"), TimeRemainingColumn())
        with stop_signals_as_request() as stop, Progress(*columns, console=console, transient=True) as progress:
            task = progress.add_task("tracking", total=len(stream), fps=0.0, keyframes=0)
            frontend.start()
            while not frontend.done.wait(0.25):
                status = frontend.status()
                progress.update(task, completed=status.frames, fps=status.fps, keyframes=store.count)
                if stop.signum is not None or frontend.error is not None:
                    break
            signum = stop.signum
            if not frontend.done.is_set():
                frontend.stop()
            frontend.join(30)
        finished = frontend.done.is_set() and frontend.error is None and signum is None
        poses, extent = None, 1.0
        if finished and store.count:
            poses, _, _ = store.poses()
            extent = median_patch_depth(store.keyframes)
        status = frontend.status()
        LOGGER.info("nerfvo: tracked %d frames at %.1f fps, %d keyframes%s", status.frames, status.fps, store.count,
                    "" if finished else " (stopped early)")
        failure = None if frontend.error is None else (str(frontend.error) or type(frontend.error).__name__)
        if finished and store.count < MIN_KEYFRAMES:
            failure = (f"{stream.root}: the tracker found {store.count} keyframes in {status.frames} frames, fewer "
                       f"than the {MIN_KEYFRAMES} a dataset needs (a static camera, or frames without texture?)")
        return FrontendRun(store.count, finished, failure, signum, poses, extent)
    finally:
        stop_logging(handler)
