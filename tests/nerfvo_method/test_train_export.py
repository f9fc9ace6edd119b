"""End to end through nerfstudio's own commands: a two-iteration ns-train nerfvo, then ns-export on it."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import trimesh
import yaml

from conftest import run_command


@pytest.fixture(scope="module")
def trained_run(tiny_sequence, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    result = run_command(
        ["ns-train", "nerfvo", "--data", str(tiny_sequence), "--output-dir", str(out), "--experiment-name", "t",
         "--timestamp", "run", "--max-num-iterations", "2", "--vis", "tensorboard"],
        cwd=out,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return out / "t" / "nerfvo" / "run", result


def test_train_writes_a_checkpoint_and_says_it_uses_ground_truth(trained_run):
    run, result = trained_run
    checkpoints = list((run / "nerfstudio_models").glob("step-*.ckpt"))
    assert len(checkpoints) == 1
    assert "ground-truth poses" in result.stdout
    config = yaml.load((run / "config.yml").read_text(), Loader=yaml.Loader)
    # Without a GPU the CPU profile is chosen, and the saved config says so (loading it rebuilds the same model).
    assert config.profile == "cpu"
    assert config.machine.device_type == "cpu"
    assert config.pipeline.model.num_levels == 8
    assert config.pipeline.model.log2_hashmap_size == 15


def test_export_writes_a_mesh(trained_run, tmp_path):
    run, _ = trained_run
    result = run_command(
        ["ns-export", "tsdf", "--load-config", str(run / "config.yml"), "--output-dir", str(tmp_path),
         "--resolution", "32", "--downscale-factor", "1", "--texture-method", "tsdf"],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    mesh = trimesh.load(tmp_path / "tsdf_mesh.ply", force="mesh")
    assert len(mesh.vertices) > 0 and np.isfinite(mesh.vertices).all()


def _train_expect_error(data, cwd):
    result = run_command(["ns-train", "nerfvo", "--data", str(data), "--max-num-iterations", "1",
                          "--vis", "tensorboard", "--output-dir", str(cwd)], cwd=cwd)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr + result.stdout
    return result.stderr.strip().splitlines()[-1]


def test_missing_data_is_one_clear_line(tmp_path):
    line = _train_expect_error(tmp_path / "does" / "not" / "exist", tmp_path)
    assert "does/not/exist" in line and "no such file" in line


def test_folder_without_frames_is_one_clear_line(tmp_path):
    (tmp_path / "empty" / "results").mkdir(parents=True)
    (tmp_path / "empty" / "traj.txt").write_text("")
    line = _train_expect_error(tmp_path / "empty", tmp_path)
    assert "results" in line and "no frame" in line


def test_unreadable_frame_is_one_clear_line(tiny_sequence, tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(tiny_sequence, seq)
    (seq / "results" / "frame000004.jpg").write_bytes(b"not a jpeg at all")
    line = _train_expect_error(seq, tmp_path)
    assert "frame000004.jpg" in line and "corrupt" in line
