"""End to end through nerfstudio's own commands: a two-iteration ns-train nerfvo, then ns-export on it."""

from __future__ import annotations

import json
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


def test_train_tracks_then_writes_a_checkpoint(trained_run, tiny_sequence):
    run, result = trained_run
    checkpoints = list((run / "nerfstudio_models").glob("step-*.ckpt"))
    assert len(checkpoints) == 1
    # The poses come from the tracker, not from the sequence's ground truth.
    assert "nerfvo: tracked 12 frames" in result.stdout and "ground-truth" not in result.stdout
    rows = np.loadtxt(run / "trajectory_tracking.txt")
    assert rows.shape == (12, 8)
    gt = np.loadtxt(tiny_sequence / "traj.txt").reshape(-1, 4, 4)
    assert not np.allclose(rows[:, 1:4], gt[:, :3, 3], atol=1e-3)  # the tracker's own world (first camera)
    from nerfvo_method.frontend.keyframe_files import INDEX, read_pose_table

    keyframes = np.loadtxt(run / INDEX, ndmin=2)  # slot, stream position (keyframes.txt itself is TUM)
    assert len(keyframes) >= 2 and len(read_pose_table(run / "keyframes.txt")[0]) == len(keyframes)
    from evo.tools import file_interface

    for name in ("keyframes.txt", "keyframes_refined.txt"):  # evo reads both as TUM trajectories
        assert file_interface.read_tum_trajectory_file(str(run / name)).num_poses == len(keyframes)
    # Every frame's refined pose, back in the tracker's world: the gauge keyframe keeps the tracker's pose.
    refined = np.loadtxt(run / "trajectory_refined.txt", ndmin=2)
    assert np.allclose(refined[:, 0], rows[:, 0])
    assert np.array_equal(keyframes[:, 0], np.arange(len(keyframes)))  # slots, in arrival (stream) order
    assert np.all(np.diff(keyframes[:, 1]) > 0)
    first = int(keyframes[0, 1])
    assert np.allclose(refined[first, 1:4], rows[first, 1:4], atol=1e-4)
    assert np.allclose(np.abs(refined[first, 4:] @ rows[first, 4:]), 1.0, atol=1e-5)
    config = yaml.load((run / "config.yml").read_text(), Loader=yaml.Loader)
    # Without a GPU the CPU profile is chosen, and the saved config says so (loading it rebuilds the same model).
    assert config.profile == "cpu"
    assert config.machine.device_type == "cpu"
    assert config.pipeline.model.num_levels == 8
    assert config.pipeline.model.log2_hashmap_size == 15


def test_export_writes_a_mesh_from_a_moved_run(trained_run, tmp_path):
    """ns-export reads a moved run from the folder of the config.yml it is given (nerfstudio's own eval_setup would
    look for the checkpoint at the stored output_dir)."""
    run, _ = trained_run
    moved = tmp_path / "moved"
    shutil.copytree(run, moved)
    away = run.with_name("away")
    run.rename(away)  # the stored folder is gone, as after a move; restored for the module's other tests
    try:
        result = run_command(
            ["ns-export", "tsdf", "--load-config", str(moved / "config.yml"), "--output-dir", str(tmp_path / "out"),
             "--resolution", "32", "--downscale-factor", "1", "--texture-method", "tsdf"],
            cwd=tmp_path,
        )
    finally:
        away.rename(run)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    said = result.stdout + result.stderr
    assert f"reading the run from {moved}" in said and f"(it was written in {run})" in said
    assert "nerfvo: tracked" not in said  # the finished run's tracking is read back, not redone
    assert not run.with_name("moved").exists()  # nothing was written at the stored place
    mesh = trimesh.load(tmp_path / "out" / "tsdf_mesh.ply", force="mesh")
    assert len(mesh.vertices) > 0 and np.isfinite(mesh.vertices).all()


def test_poisson_export_writes_a_mesh(trained_run, tmp_path):
    """nerfstudio's point-cloud exporters size their ray batches through the datamanager's pixel sampler."""
    run, _ = trained_run
    result = run_command(
        ["ns-export", "poisson", "--load-config", str(run / "config.yml"), "--output-dir", str(tmp_path),
         "--num-points", "5000", "--num-rays-per-batch", "2048", "--remove-outliers", "False",
         "--texture-method", "point_cloud"],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    mesh = trimesh.load(tmp_path / "poisson_mesh.ply", force="mesh")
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


def test_ground_truth_oracle_mode_says_so(tiny_sequence, tmp_path):
    result = run_command(
        ["ns-train", "nerfvo", "--data", str(tiny_sequence), "--output-dir", str(tmp_path), "--max-num-iterations",
         "1", "--vis", "tensorboard", "--pipeline.datamanager.dataparser.pose-source", "ground-truth"],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "ground-truth poses" in result.stdout and "nerfvo: tracked" not in result.stdout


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


def test_eval_writes_metrics_tables_and_pictures(trained_run, tmp_path):
    import json

    run, _ = trained_run
    out = tmp_path / "eval"
    result = run_command(["nerfvo-eval", "--load-config", str(run / "config.yml"), "--output-dir", str(out),
                          "--options.num-frames", "6", "--options.picture-frames", "2"], cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("tracking_all", "tracking_keyframes", "refined_all", "refined_keyframes"):
        assert metrics["ate"][key]["rmse"] >= 0
    assert metrics["ate"]["tracking_all"]["frames"] == 12
    assert metrics["novel_views"]["frames"] == 6 and 0 < metrics["novel_views"]["psnr"] < 100
    assert metrics["novel_views"]["lpips_available"] in (True, False)
    assert metrics["geometry"]["reference"].endswith("mesh.ply")  # the generated room's own mesh
    assert metrics["runtime"]["tracking_fps"] > 0 and metrics["runtime"]["mapping_iterations"] == 2
    for name in ("metrics.md", "trajectory.png", "views.png"):
        assert (out / name).stat().st_size > 0
    assert "| all frames |" in (out / "metrics.md").read_text()


def test_eval_of_a_missing_config_is_one_clear_line(tmp_path):
    result = run_command(["nerfvo-eval", "--load-config", str(tmp_path / "nope.yml")], cwd=tmp_path)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert "nope.yml: no such file" in result.stderr.strip().splitlines()[-1]


def test_omnidata_prior_without_its_checkpoint_is_one_clear_line(tiny_sequence, tmp_path):
    result = run_command(["ns-train", "nerfvo", "--data", str(tiny_sequence), "--max-num-iterations", "1",
                          "--vis", "tensorboard", "--output-dir", str(tmp_path),
                          "--pipeline.datamanager.dense.backend", "omnidata"], cwd=tmp_path)
    assert result.returncode != 0 and "Traceback" not in result.stderr + result.stdout
    assert "omnidata-depth-checkpoint" in result.stderr.strip().splitlines()[-1]


def test_eval_of_a_run_without_a_surface_says_the_mesh_is_empty(trained_run, tmp_path, monkeypatch):
    """A run too short to give a surface: one line saying so and the geometry left unscored, not 'accuracy inf'."""
    import io
    import json

    import trimesh
    from rich.console import Console

    from nerfvo_method.eval import mesh_metrics
    from nerfvo_method.eval.run import EvalOptions, evaluate

    monkeypatch.setattr(mesh_metrics, "tsdf_fusion", lambda *args, **kwargs: trimesh.Trimesh())
    run, _ = trained_run
    text = io.StringIO()
    evaluate(run / "config.yml", tmp_path / "eval", None, EvalOptions(num_frames=3, picture_frames=2),
             Console(file=text, width=200))
    assert "the mesh is empty" in text.getvalue() and "inf" not in text.getvalue()
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["geometry"]["empty"] is True and "accuracy_cm" not in metrics["geometry"]
    assert "| n/a | n/a |" in (tmp_path / "eval" / "metrics.md").read_text()


def test_a_moved_run_evaluates_as_itself_and_a_corrupt_checkpoint_is_one_line(trained_run, tmp_path):
    """Every file is read from the folder of the given config.yml, not from the paths stored at training."""
    run, _ = trained_run
    moved = tmp_path / "elsewhere" / "run"
    shutil.copytree(run, moved)
    config = moved / "config.yml"
    config.write_text(config.read_text().replace(str(run.parent.parent.parent), "/nonexistent/moved-away"))
    result = run_command(["nerfvo-eval", "--load-config", str(config), "--output-dir", str(tmp_path / "eval"),
                          "--options.num-frames", "3", "--options.picture-frames", "2"], cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert (tmp_path / "eval" / "metrics.json").is_file()
    (checkpoint,) = (moved / "nerfstudio_models").glob("step-*.ckpt")
    checkpoint.write_bytes(checkpoint.read_bytes()[:5000])
    result = run_command(["nerfvo-eval", "--load-config", str(config), "--output-dir", str(tmp_path / "eval2")],
                         cwd=tmp_path)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert f"{checkpoint}: not a readable checkpoint" in result.stderr.strip().splitlines()[-1]


def test_a_run_exports_as_a_dataset_that_nerfstudios_own_dataparser_reads(trained_run, tmp_path):
    """nerfvo-export-dataset writes transforms.json; nerfstudio's own dataparser reads back the run's refined poses
    (after the named OpenCV -> nerfstudio conversion; `--orientation tracker`: the tracker's world, unturned), its
    depth images and its patch cloud. (Training nerfacto on it is not tested here: nerfacto builds LPIPS, whose
    AlexNet weights it would download.)"""
    import torch
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    from nerfvo_method.conventions import opencv_to_nerfstudio
    from nerfvo_method.frontend.keyframe_files import read_keyframes, read_pose_table

    run, _ = trained_run
    out = tmp_path / "dataset"
    result = run_command(["nerfvo-export-dataset", "--load-config", str(run / "config.yml"), "--output-dir",
                          str(out), "--orientation", "tracker"], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert f"ns-train nerfacto --data {out}" in result.stdout
    transforms = json.loads((out / "transforms.json").read_text())
    assert np.array_equal(transforms["applied_transform"], np.eye(4)[:3]) and "orientation_override" not in transforms
    frames, _, refined = read_pose_table(run / "keyframes_refined.txt")
    expected = {f"frame_{k:06d}.png": opencv_to_nerfstudio(pose)[:3] for k, pose in zip(frames, refined)}
    parser = NerfstudioDataParserConfig(data=out, orientation_method="none", center_method="none",
                                        auto_scale_poses=False, train_split_fraction=1.0,
                                        load_3D_points=True).setup()
    outputs = parser.get_dataparser_outputs("train")
    assert len(outputs.image_filenames) == len(expected) >= 3
    for name, camera_to_world in zip(outputs.image_filenames, outputs.cameras.camera_to_worlds):
        assert np.allclose(camera_to_world.double().numpy(), expected[name.name], atol=1e-6)
    patches = sum(int((np.isfinite(k.patch_depth) & (k.patch_depth > 0)).sum()) for k in read_keyframes(run))
    assert outputs.metadata["points3D_xyz"].shape == (patches, 3)
    assert torch.isfinite(outputs.metadata["points3D_xyz"]).all()
    assert len(outputs.metadata["depth_filenames"]) == len(expected)
