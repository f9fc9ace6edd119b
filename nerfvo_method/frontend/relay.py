"""The front end of mapping: the tracker (its own process) and the dense-geometry stage (a thread) feed the store.

    frames --(tracker process: Tracker(t, image))--> relay thread --> bounded queue of events
           --(dense thread: DenseStage)--> store

The tracker runs in its own process (`tracking_process.py`: its small tensor operations would otherwise wait on the
trainer's interpreter lock), reading frames as fast as it can (or at a sensor rate); the relay thread passes its
events on and keeps `trajectory_tracking.txt` in the run directory up to date; the dense thread computes each
keyframe's prior, inserts it in the `KeyframeStore`, writes it to the run directory and passes the window's pose
updates on. A thread that fails records its error, closes the store (so a waiting trainer wakes up and raises it)
and stops the rest; where the tracker stopped at bad input, the dense thread first gives the keyframes it was sent
their priors and writes them."""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import numpy as np

from nerfvo_method.dense.stage import DenseStage
from nerfvo_method.frontend.keyframe_files import KeyframeWriter
from nerfvo_method.frontend.keyframe_store import KeyframeStore
from tracker.config import TrackerConfig
from tracker.events import KeyframeEvent, TrackingLost
from tracker.keyframe import Keyframe
from tracker.trajectory import Trajectory
from tracker.trajectory_io import write_tum

if TYPE_CHECKING:
    from nerfvo_method.frontend.tracking_process import TrackerProcess

LOGGER = logging.getLogger("nerfvo.frontend")
_END = object()


@dataclass(frozen=True)
class _Failed:
    """The relay's last item after the tracker reported a failure: the dense thread finishes the keyframes it holds,
    then raises `error`."""

    error: BaseException


class FrontendError(RuntimeError):
    """A front-end thread failed; the message names the frame or file and the problem."""


@dataclass(frozen=True)
class TrackingStatus:
    frames: int
    """Frames tracked so far"""
    total: int
    """Frames in the stream"""
    fps: float
    done: bool


class Frontend:
    """Owns the tracker's process and the two threads; the store stays the datamanager's."""

    def __init__(self, stream, tracker_config: TrackerConfig, stage: DenseStage, store: KeyframeStore,
                 run_dir: Path, fps: Optional[float] = None, queue_size: int = 8,
                 started: Optional["TrackerProcess"] = None):
        """`started`: the tracker's process, already started on `stream` (`start_tracker_process`); None: `start()`
        starts it."""
        self.stream, self.tracker_config, self.stage, self.store = stream, tracker_config, stage, store
        self._started = started
        self.run_dir = Path(run_dir)
        self.fps = fps
        self.writer = KeyframeWriter(self.run_dir, background=True)
        """The keyframes' files, written beside the dense thread's stereo."""
        self._rescaled: set[int] = set()
        """Keyframes whose prior was rescaled since their files were written (the dense thread's own)."""
        self.priors_rescaled = 0
        """How many times a prior was rescaled to its keyframe's moved patch depths."""
        self.priors_recomputed = 0
        """How many provisional priors were computed again against farther keyframes (`DenseStage.upgrades`)."""
        self._events: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._trajectory: Optional[Trajectory] = None
        self._frames = 0
        self._start = 0.0
        self._seconds = float("nan")
        self.error: Optional[BaseException] = None
        self._process = None
        self.tracking_done = threading.Event()
        self.done = threading.Event()
        self._threads = [
            threading.Thread(target=self._guard, args=(self._track,), name="nerfvo-tracking-relay", daemon=True),
            threading.Thread(target=self._guard, args=(self._densify,), name="nerfvo-dense", daemon=True),
        ]

    # ---- control -------------------------------------------------------------------------------------------------

    def start(self) -> None:
        self._start = time.perf_counter()
        for thread in self._threads:
            thread.start()

    def stop(self) -> None:
        """Asks the tracker and both threads to stop after the frame / keyframe in hand."""
        self._stop.set()

    def join(self, timeout: Optional[float] = None) -> None:
        """Waits for both threads and, where they have ended, for the keyframe files asked for (a stopped dense
        thread leaves its last writes running); a failed write becomes the front end's error."""
        for thread in self._threads:
            thread.join(timeout)
        if any(thread.is_alive() for thread in self._threads):
            return
        try:
            self.writer.flush()
        except Exception as err:  # noqa: BLE001 - reported as the run's failure, with the file it names
            if self.error is None:
                self.error = err

    def raise_if_failed(self) -> None:
        if self.error is not None:
            raise FrontendError(str(self.error)) from self.error

    def trajectory(self) -> Optional[Trajectory]:
        """The tracker's latest estimate of every frame tracked so far."""
        with self._lock:
            return self._trajectory

    def status(self) -> TrackingStatus:
        with self._lock:
            frames = self._frames
            seconds = self._seconds if self.tracking_done.is_set() else time.perf_counter() - self._start
        return TrackingStatus(frames, len(self.stream), frames / seconds if seconds > 0 else 0.0,
                              self.tracking_done.is_set())

    # ---- threads -------------------------------------------------------------------------------------------------

    def _guard(self, body) -> None:
        try:
            body()
        except BaseException as err:  # noqa: BLE001 - every failure must reach the trainer
            LOGGER.debug("%s failed: %s", threading.current_thread().name, err)  # the trainer reports it, once
            if self.error is None:
                self.error = err
            self._stop.set()
            self.store.fail(err)
            self.tracking_done.set()
            self.done.set()

    def _put(self, item) -> None:
        while not self._stop.is_set():
            try:
                self._events.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def _track(self) -> None:
        """Starts the tracker process (unless it was given) and relays its messages: events to the dense thread,
        trajectories to `trajectory()` and the run directory, a failure to `error`."""
        from nerfvo_method.frontend.tracking_process import TrackingFailed, TrajectorySnapshot, start_tracker_process

        started = self._started or start_tracker_process(self.stream, self.tracker_config, self.run_dir, self.fps)
        process, messages, stop = started.process, started.messages, started.stop
        self._process = process
        failure: Optional[FrontendError] = None
        try:
            while True:
                if self._stop.is_set():
                    stop.set()
                try:
                    item = messages.get(timeout=0.2)
                except queue.Empty:
                    if not process.is_alive() and messages.empty():
                        raise RuntimeError(f"the tracker process died (exit code {process.exitcode})") from None
                    continue
                if isinstance(item, TrajectorySnapshot):
                    self._take(item)
                    if item.final:
                        break
                elif isinstance(item, TrackingFailed):
                    failure = FrontendError(item.message)
                    break
                else:
                    self._put(item)
        finally:
            stop.set()
            process.join(10)
            if process.is_alive():
                process.terminate()
        self.tracking_done.set()
        self._put(_END if failure is None else _Failed(failure))

    def _take(self, snapshot) -> None:
        trajectory = snapshot.trajectory
        with self._lock:
            self._trajectory, self._frames = trajectory, len(trajectory.timestamps)
            if snapshot.final:
                self._seconds = snapshot.seconds
        if snapshot.save:
            write_tum(self.run_dir / "trajectory_tracking.txt", trajectory.timestamps, trajectory.world_from_cam,
                      trajectory.lost, trajectory.segment)
            # the figures with the trajectory, so that a run that fails keeps them too
            frames = len(trajectory.timestamps)
            summary = {"tracking_frames": frames, "tracking_seconds": snapshot.seconds,
                       "tracking_fps": frames / snapshot.seconds if snapshot.seconds > 0 else 0.0,
                       "keyframes": int(trajectory.keyframe.sum()), "tracker": "own process",
                       "finished": bool(snapshot.final)}
            (self.run_dir / "runtime_tracking.json").write_text(json.dumps(summary, indent=2) + "\n")

    def _densify(self) -> None:
        while True:
            try:
                item = self._events.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            failed = isinstance(item, _Failed)
            final = failed or item is _END
            if isinstance(item, KeyframeEvent):
                self.stage.add(item)
                if self.store.update_window(item.window_frame_indices, item.window_world_from_cam):
                    self._write_poses()
                self._realign(item.window_frame_indices)
            elif isinstance(item, TrackingLost):
                LOGGER.warning("frame %d: tracking lost (%s)", item.frame_index, item.reason)
            for k in self.stage.ready(final=final):
                if self._stop.is_set():
                    return
                self._insert(k)
            for k in self.stage.upgrades(final=final):
                self._upgrade(k)
            self.stage.forget_images(self._image_file)
            if final:
                if not failed:
                    self.store.finish()
                self._rewrite(list(self._rescaled))
                self._write_poses()
                self.writer.flush()
                if failed:
                    raise item.error  # (`_guard` records it and fails the store)
                self.done.set()
                return

    def _realign(self, window) -> None:
        """Rescales the priors of window keyframes whose patch depths the tracker has moved; a rescaled keyframe's
        files are rewritten once it has left the window (its depths are final then) or at the end."""
        for k, factor, patch_depth in self.stage.rescales(window):
            if self.store.rescale_prior_depth(k, factor, patch_depth):
                if not self.store.pixels:  # the prior is in the keyframe's file alone
                    self.writer.rescale_depth(k, factor, patch_depth)
                else:
                    self._rescaled.add(k)
                self.priors_rescaled += 1
                LOGGER.debug("keyframe %d: prior depth rescaled by %.3f", k, factor)
        inside = set(map(int, window))
        self._rewrite([k for k in self._rescaled if k not in inside])

    def _rewrite(self, frame_indices) -> None:
        for k in frame_indices:
            slot = self.store.slot_of(k)
            self.writer.write(replace(self.store.keyframes[slot], prior=self.store.prior(slot)), image=False)
            self._rescaled.discard(k)

    def _image_file(self, k: int) -> np.ndarray:
        """Keyframe k's image, read back from its file (the dense stage keeps the newest keyframes' alone)."""
        return self.writer.read_image(k)

    def _insert(self, k: int) -> None:
        prior = self.stage.prior(k)
        keyframe = replace(self.stage.view(k), prior=prior)
        self.writer.write(keyframe)
        self.store.insert(keyframe)
        self._write_poses()

    def _upgrade(self, k: int) -> None:
        """Computes keyframe k's provisional prior again (its stereo neighbours now have a baseline) and puts it in
        the store and the run directory in place of the old one."""
        prior = self.stage.prior(k)
        if prior is None or not self.store.replace_prior(k, prior, self.stage.patch_depth[k]):
            return
        self.priors_recomputed += 1
        if self.store.pixels:
            self._rewrite([k])  # (its files hold the store's prior now, a rescale pending for them too)
        else:
            self.writer.write(replace(self.store.keyframes[self.store.slot_of(k)], prior=prior), image=False)
        LOGGER.debug("keyframe %d: prior computed again against keyframes %s", k, self.stage.matched.get(k))

    def _write_poses(self) -> None:
        poses, _, _ = self.store.poses()
        k = len(poses)
        self.writer.write_poses(self.store.frame_index[:k], self.store.timestamps[:k], poses)


def median_patch_depth(keyframes: list[Keyframe]) -> float:
    """The scene's extent for the scene transform: the median patch depth over the given keyframes."""
    depths = np.concatenate([k.patch_depth[np.isfinite(k.patch_depth) & (k.patch_depth > 0)] for k in keyframes])
    return float(np.median(depths)) if len(depths) else 1.0
