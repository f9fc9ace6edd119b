"""A static camera or frames without texture: the tracker never initialises, and that is said, not passed off as a
trajectory of identity poses."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from conftest import run_command


def _folder(tiny_sequence, tmp_path, kind: str):
    folder = tmp_path / kind
    folder.mkdir()
    first = cv2.imread(str(sorted((tiny_sequence / "results").glob("frame*.jpg"))[0]))
    for i in range(20):
        image = first if kind == "static" else np.full_like(first, 128)
        cv2.imwrite(str(folder / f"{i:04d}.png"), image)
    (folder / "calib.txt").write_text("40 40 31.5 23.5\n")
    return folder


@pytest.mark.parametrize("kind", ["static", "grey"])
def test_nerfvo_track_says_it_could_not_initialise(tiny_sequence, tmp_path, kind):
    folder = _folder(tiny_sequence, tmp_path, kind)
    out = tmp_path / "traj.txt"
    result = run_command(["nerfvo-track", str(folder), "--out", str(out)], cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stdout + result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert "could not initialise in 20 frames" in line
    assert ("19 without motion" if kind == "static" else "without texture") in line
    assert np.loadtxt(out).shape == (20, 8)


def test_ns_train_does_not_map_fewer_keyframes_than_it_starts_from(tiny_sequence, tmp_path):
    folder = _folder(tiny_sequence, tmp_path, "static")
    result = run_command(["ns-train", "nerfvo", "--data", str(folder), "--output-dir", str(tmp_path / "runs"),
                          "--max-num-iterations", "2", "--vis", "tensorboard"], cwd=tmp_path)
    assert result.returncode != 0 and "Traceback" not in result.stdout + result.stderr
    assert "fewer than the 3 mapping starts from" in result.stderr.strip().splitlines()[-1]
    run = next((tmp_path / "runs").rglob("config.yml")).parent
    assert (run / "failed.txt").read_text().startswith(f"{folder}: the tracker found")  # kept: its trajectory


def test_nerfvo_process_writes_no_dataset_without_keyframes(tiny_sequence, tmp_path):
    folder = _folder(tiny_sequence, tmp_path, "static")
    out = tmp_path / "dataset"
    result = run_command(["nerfvo-process", str(folder), str(out)], cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stdout + result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert "keyframes in 20 frames, fewer than the 3 a dataset needs" in line and "no dataset written" in line
    assert not (out / "transforms.json").exists() and (out / "nerfvo" / "trajectory_tracking.txt").is_file()


def test_nerfvo_track_stops_waiting_for_motion_after_its_patience(tiny_sequence, tmp_path):
    folder = _folder(tiny_sequence, tmp_path, "static")
    out = tmp_path / "traj.txt"
    result = run_command(["nerfvo-track", str(folder), "--out", str(out), "--tracker.init-patience", "12"],
                         cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stdout + result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert "could not initialise in 12 frames (11 without motion" in line and "stopped waiting for motion" in line
    assert np.loadtxt(out).shape == (12, 8)
