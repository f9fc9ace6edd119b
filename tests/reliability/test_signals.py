"""SIGTERM and SIGHUP end `nerfvo-track` and `ns-train nerfvo` as Ctrl-C does: what was computed is written, and the
exit status is 128 + the signal's number."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import BIN, long_folder, sigterm_once_training
from dataparsers.detect import open_stream
from tracker.config import TrackerConfig
from tracker.run import track_stream
from tracker.signals import exit_code, stop_signals_as_interrupt, stop_signals_as_request, Terminated


def test_a_stop_signal_is_recorded_or_raised_and_the_handlers_come_back():
    before = signal.getsignal(signal.SIGTERM)
    with stop_signals_as_request() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        assert stop.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before
    with pytest.raises(Terminated) as caught, stop_signals_as_interrupt():
        os.kill(os.getpid(), signal.SIGHUP)
        time.sleep(1)
    assert caught.value.signum == signal.SIGHUP and isinstance(caught.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGHUP) is not None and exit_code(signal.SIGTERM) == 143


class _SignalAt:
    """A frame stream that sends this process a signal when frame `at` is read."""

    def __init__(self, stream, at: int, signum: int):
        self._stream, self._at, self._signum = stream, at, signum

    def __getattr__(self, name):
        return getattr(self._stream, name)

    def __len__(self) -> int:
        return len(self._stream)

    def image(self, i: int):
        if i == self._at:
            os.kill(os.getpid(), self._signum)
        return self._stream.image(i)

    image_or_skip = image


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_tracking_stops_between_frames_and_writes_what_it_tracked(tiny_sequence, tmp_path, signum):
    stream = _SignalAt(open_stream(tiny_sequence), at=9, signum=signum)
    out = tmp_path / "traj.txt"
    run = track_stream(stream, TrackerConfig(), out)
    assert run.interrupted == signum and f"interrupted by {signal.Signals(signum).name}" in run.failed
    assert len(run.trajectory.timestamps) == 10  # the frame in hand is finished, then tracking stops
    assert np.loadtxt(out).shape == (10, 8) and np.isfinite(np.loadtxt(out)).all()


def test_nerfvo_track_on_sigterm_writes_the_trajectory_and_exits_143(tiny_sequence, tmp_path):
    data = long_folder(tiny_sequence, tmp_path / "long", 3000)
    out = tmp_path / "traj.txt"
    process = subprocess.Popen([str(BIN / "nerfvo-track"), str(data), "--out", str(out)], cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not out.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)  # the trajectory so far is written within SAVE_SECONDS of the start of tracking
    assert process.poll() is None, process.communicate()
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 143, stderr
    assert "interrupted by SIGTERM" in stderr and "Traceback" not in stdout + stderr
    rows = np.loadtxt(out, ndmin=2)
    assert 0 < len(rows) < 3000 and rows.shape[1] == 8


def test_ns_train_on_sigterm_saves_a_checkpoint_and_the_trajectories(tiny_sequence, tmp_path):
    returncode, text = sigterm_once_training(
        ["ns-train", "nerfvo", "--data", str(tiny_sequence), "--output-dir", str(tmp_path / "runs"),
         "--experiment-name", "t", "--timestamp", "run", "--max-num-iterations", "1000000", "--vis",
         "tensorboard", "--steps-per-eval-image", "1000000", "--steps-per-eval-batch", "1000000",
         "--steps-per-eval-all-images", "1000000", "--steps-per-save", "1000000", "--logging.steps-per-log", "5"],
        tmp_path)
    assert returncode == 143, text[-3000:]
    assert "SIGTERM at step" in text and "Traceback" not in text
    run = tmp_path / "runs" / "t" / "nerfvo" / "run"
    assert list((run / "nerfstudio_models").glob("*.ckpt"))
    for name in ("trajectory_tracking.txt", "trajectory_refined.txt", "keyframes_refined.txt", "runtime_mapping.json"):
        assert (run / name).is_file(), name
