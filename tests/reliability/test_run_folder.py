"""What a run's folder keeps: its log (every stage's messages, timed), the tracking figures in tensorboard, and a
resumed run that takes the finished tracking of the run it resumes instead of tracking the sequence again."""

from __future__ import annotations

import json
import shutil

import numpy as np

from conftest import run_command


def _train(data, out, timestamp, *extra):
    result = run_command(["ns-train", "nerfvo", "--data", str(data), "--output-dir", str(out), "--experiment-name", "t",
                          "--timestamp", timestamp, "--max-num-iterations", "3", "--vis", "tensorboard",
                          "--logging.steps-per-log", "1", *extra], cwd=out)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return out / "t" / "nerfvo" / timestamp, result


def _scalars(run, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run)).Reload()
    return [event.value for event in events.Scalars(tag)] if tag in events.Tags()["scalars"] else []


def test_the_log_the_tracking_scalars_and_a_resume_that_reuses_the_tracking(tiny_sequence, tmp_path):
    data = tmp_path / "seq"
    shutil.copytree(tiny_sequence, data)
    bad = sorted((data / "results").glob("frame*.jpg"))[11]
    bad.write_bytes(bad.read_bytes()[:400])
    first, result = _train(data, tmp_path, "first", "--pipeline.datamanager.dataparser.skip-bad-frames", "True",
                           "--minutes-per-save", "1e-9", "--save-only-latest-checkpoint", "False")
    assert "Traceback" not in result.stdout + result.stderr
    # A checkpoint after each of the 3 iterations: the time cadence, far below nerfstudio's 2000 steps.
    assert sorted(p.name for p in (first / "nerfstudio_models").glob("*.ckpt")) == [
        f"step-{s:09d}.ckpt" for s in range(3)]

    log = (first / "nerfvo.log").read_text().splitlines()
    assert all(line[:4].isdigit() for line in log)  # each line starts with its time
    assert any("nerfvo-tracker" in line and f"skipping frame 11: {bad}" in line for line in log)
    assert any("MainProcess nerfvo INFO: nerfvo: tracking 12 frames" in line for line in log)
    frames = _scalars(first, "Tracking/frames")
    assert frames and all(0 <= f <= 12 for f in frames)
    assert _scalars(first, "Tracking/keyframes") and _scalars(first, "Tracking/fps")
    tracked = np.loadtxt(first / "trajectory_tracking.txt")
    assert tracked.shape == (12, 8)

    second, result = _train(data, tmp_path, "second", "--load-dir", str(first / "nerfstudio_models"),
                            "--pipeline.datamanager.dataparser.skip-bad-frames", "True")
    log = (second / "nerfvo.log").read_text()
    assert "its keyframes and poses are reused, not tracked again" in log
    assert "nerfvo-tracker" not in log and "tracking 12 frames" not in log  # no tracker process ran
    assert np.array_equal(np.loadtxt(second / "trajectory_tracking.txt"), tracked)
    assert (second / "keyframes.txt").read_text() == (first / "keyframes.txt").read_text()
    assert (second / "nerfstudio_models").is_dir() and (second / "trajectory_refined.txt").is_file()
    runtime = json.loads((second / "runtime_mapping.json").read_text())
    assert runtime["mapping_iterations"] > runtime["mapping_iterations_this_run"] > 0  # counted on from the checkpoint


def test_a_resume_from_unfinished_tracking_tracks_again(tiny_sequence, tmp_path):
    first, _ = _train(tiny_sequence, tmp_path, "first")
    runtime = json.loads((first / "runtime_tracking.json").read_text())
    (first / "runtime_tracking.json").write_text(json.dumps({**runtime, "finished": False}))
    second, result = _train(tiny_sequence, tmp_path, "second", "--load-dir", str(first / "nerfstudio_models"))
    log = (second / "nerfvo.log").read_text()
    assert "the sequence is tracked again, as its tracking stopped after 12 frames" in log
    assert "tracking 12 frames" in log
