"""`nerfvo-process DATA OUT`: a sequence in, a nerfstudio dataset out, which nerfstudio's own dataparser reads at
nerfvo's poses and on which stock nerfacto trains."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import BIN, long_folder, run_command, sigterm_once_training


def applied(transforms: dict) -> np.ndarray:
    """(4, 4) the dataset's world from the trajectory files' (transforms.json's applied_transform)."""
    return np.vstack([np.array(transforms["applied_transform"], np.float64), [0.0, 0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def processed(tiny_sequence, tmp_path_factory):
    out = tmp_path_factory.mktemp("processed") / "dataset"
    result = run_command(["nerfvo-process", str(tiny_sequence), str(out), "--frames", "all", "--refine", "2"],
                         cwd=out.parent)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return out, result


def test_every_tracked_frame_is_written_at_its_refined_pose(processed):
    from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

    from nerfvo_method.conventions import opencv_to_nerfstudio
    from tracker.trajectory_io import read_lost_timestamps, read_tum

    out, result = processed
    run = out / "nerfvo"
    assert f"next: ns-train nerfacto --data {out}" in result.stdout
    assert (run / "config.yml").is_file() and list((run / "nerfstudio_models").glob("step-*.ckpt"))
    timestamps, refined = read_tum(run / "trajectory_refined.txt")
    lost = read_lost_timestamps(run / "trajectory_tracking.txt")
    kept = [i for i, t in enumerate(timestamps) if not np.any(np.abs(lost - t) < 1e-6)]
    transforms = json.loads((out / "transforms.json").read_text())
    assert len(transforms["frames"]) == len(kept) == 12 - len(lost)
    assert "depth_file_path" not in transforms["frames"][0]  # priors exist for keyframes only
    # nerfstudio's dataparser at --downscale-factor 2 reads images_2/ and halves the intrinsics.
    parser = NerfstudioDataParserConfig(data=out, orientation_method="none", center_method="none",
                                        auto_scale_poses=False, train_split_fraction=1.0, downscale_factor=2,
                                        load_3D_points=True).setup()
    outputs = parser.get_dataparser_outputs("train")
    assert all(name.parent.name == "images_2" and name.is_file() for name in outputs.image_filenames)
    assert float(outputs.cameras.fx[0]) == pytest.approx(transforms["fl_x"] / 2)
    for i, camera_to_world in zip(kept, outputs.cameras.camera_to_worlds):
        assert np.allclose(camera_to_world.double().numpy(), opencv_to_nerfstudio(applied(transforms) @ refined[i])[:3],
                           atol=1e-6)
    # The world is turned to the scene's planes (a rotation) and nerfstudio told to keep it.
    assert transforms["orientation_override"] == "none" and "orientation" in transforms
    assert np.allclose(applied(transforms)[:3, :3] @ applied(transforms)[:3, :3].T, np.eye(3), atol=1e-9)
    assert np.allclose(applied(transforms)[:3, 3], 0.0)
    assert outputs.metadata["points3D_xyz"].shape[0] > 0


def test_stock_nerfacto_trains_on_the_dataset(processed, tmp_path):
    """nerfacto builds LPIPS, whose AlexNet weights torchvision would download: the test creates them (random).
    Then nerfstudio's ns-eval scores it."""
    import torch
    import torchvision

    from nerfvo_method.offline import alexnet_weights_path

    torch_home = tmp_path / "torch"
    weights = torch_home / "hub" / alexnet_weights_path().relative_to(torch.hub.get_dir())  # $TORCH_HOME/hub
    weights.parent.mkdir(parents=True)
    torch.save(torchvision.models.alexnet().state_dict(), weights)
    out, _ = processed
    result = run_command(["ns-train", "nerfacto", "--data", str(out), "--output-dir", str(tmp_path / "runs"),
                          "--max-num-iterations", "2", "--vis", "tensorboard", "--machine.device-type", "cpu",
                          "--mixed-precision", "False", "--pipeline.datamanager.images-on-gpu", "False",
                          # An eighth of the default 4096 rays: about half the time on a CPU.
                          "--pipeline.datamanager.train-num-rays-per-batch", "512"],
                         cwd=tmp_path, env_extra={"TORCH_HOME": str(torch_home)})
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    (config,) = (tmp_path / "runs").rglob("config.yml")
    assert list(config.parent.glob("nerfstudio_models/step-*.ckpt"))
    # nerfstudio's own ns-eval reads the checkpoint (torch >= 2.6 loads with weights_only; the plugin allows it).
    result = run_command(["ns-eval", "--load-config", str(config), "--output-path", str(tmp_path / "eval.json")],
                         cwd=tmp_path, env_extra={"TORCH_HOME": str(torch_home)})
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert np.isfinite(json.loads((tmp_path / "eval.json").read_text())["results"]["psnr"])


def test_a_wrong_frames_choice_fails_before_tracking(tiny_sequence, tmp_path):
    result = run_command(["nerfvo-process", str(tiny_sequence), str(tmp_path / "out"), "--frames", "every-0"],
                         cwd=tmp_path)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert "--frames every-0: expected 'keyframes', 'all' or 'every-N'" in result.stderr
    assert not (tmp_path / "out").exists()


def test_an_output_folder_that_cannot_be_made_fails_before_tracking(tiny_sequence, tmp_path):
    (tmp_path / "a_file").write_text("not a folder")
    out = tmp_path / "a_file" / "out"
    result = run_command(["nerfvo-process", str(tiny_sequence), str(out), "--frames", "all"], cwd=tmp_path)
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr[-3000:]
    assert f"nerfvo-process: {out}: the output folder cannot be made" in result.stderr


def test_a_stopped_run_still_writes_its_dataset(tiny_sequence, tmp_path):
    """SIGTERM during --refine: the checkpoint and the trajectories are saved, the dataset is written from them, and
    the exit status is the signal's (143)."""
    out = tmp_path / "dataset"
    returncode, text = sigterm_once_training(["nerfvo-process", str(tiny_sequence), str(out), "--refine", "1000000"],
                                             tmp_path)
    assert returncode == 143, text[-3000:]
    assert "writing the dataset from what was tracked and refined so far" in text and "Traceback" not in text
    frames = json.loads((out / "transforms.json").read_text())["frames"]
    assert len(frames) >= 3 and all((out / f["file_path"]).is_file() for f in frames)


def test_the_tracker_s_poses_are_written_without_nerfstudio_and_a_refine_reuses_them(tiny_sequence, tmp_path):
    """--refine 0 runs the front end alone (nerfstudio is never imported): the keyframes at the tracked poses with
    their priors. A later --refine into the same folder replays that tracking instead of tracking again."""
    from nerfvo_method.conventions import opencv_to_nerfstudio
    from nerfvo_method.frontend.keyframe_files import read_pose_table

    out = tmp_path / "dataset"
    script = ("import sys; from nerfvo_method.process import entrypoint\n"
              "try:\n    entrypoint()\n"
              "finally:\n    print('imported nerfstudio:', any(m.startswith('nerfstudio') for m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", script, str(tiny_sequence), str(out)], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "imported nerfstudio: False" in result.stdout and f"next: ns-train nerfacto --data {out}" in result.stdout
    run = out / "nerfvo"
    frames, _, poses = read_pose_table(run / "keyframes.txt")
    transforms = json.loads((out / "transforms.json").read_text())
    assert len(transforms["frames"]) == len(frames) >= 3
    for frame, pose in zip(transforms["frames"], poses):
        assert np.allclose(frame["transform_matrix"], opencv_to_nerfstudio(applied(transforms) @ pose), atol=1e-6)
        assert (out / frame["depth_file_path"]).is_file() and (out / frame["file_path"]).is_file()
    assert (run / "scene_transform.json").is_file() and not (run / "config.yml").exists()

    result = run_command(["nerfvo-process", str(tiny_sequence), str(out), "--refine", "2"], cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert (run / "nerfvo.log").read_text().count("nerfvo.tracking INFO: tracking ") == 1  # not tracked again
    refined, _, _ = read_pose_table(run / "keyframes_refined.txt")
    assert list(refined) == list(frames)


def test_a_stopped_tracking_still_writes_its_dataset(tiny_sequence, tmp_path):
    """SIGTERM while --refine 0 tracks: the frames tracked so far are written, and the exit status is 143."""
    data = long_folder(tiny_sequence, tmp_path / "long", 3000)
    out = tmp_path / "dataset"
    process = subprocess.Popen([str(BIN / "nerfvo-process"), str(data), str(out), "--frames", "all"], cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    trajectory = out / "nerfvo" / "trajectory_tracking.txt"
    deadline = time.monotonic() + 180
    while not trajectory.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)  # written every 50 frames tracked
    assert process.poll() is None, process.communicate()
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=180)
    assert process.returncode == 143, stdout[-3000:] + stderr[-3000:]
    assert "stopped; writing the dataset from what was tracked so far" in stdout
    assert "Traceback" not in stdout + stderr
    frames = json.loads((out / "transforms.json").read_text())["frames"]
    assert 50 <= len(frames) < 3000 and all((out / f["file_path"]).is_file() for f in frames)
    # (the images written ahead of the tracking, past where it stopped, are removed)
    for folder in ("images", "images_2", "images_4"):
        assert len(list((out / folder).glob("frame_*.jpg"))) == len(frames), folder


def test_a_bad_frame_ends_tracking_and_every_keyframe_before_it_is_written(tiny_sequence, tmp_path):
    """A truncated frame mid-sequence: one line naming it, and the dataset holds every keyframe the tracker made
    before it, each with its prior (the dense stage finishes them before the failure is reported)."""
    from nerfvo_method.frontend.keyframe_files import read_pose_table

    data = long_folder(tiny_sequence, tmp_path / "long", 60)
    bad = data / "00040.jpg"
    content = bad.read_bytes()
    bad.unlink()  # (a hard link into the shared sequence)
    bad.write_bytes(content[:400])
    out = tmp_path / "dataset"
    result = run_command(["nerfvo-process", str(data), str(out), "--frames", "keyframes"], cwd=tmp_path,
                         env_extra={"COLUMNS": "400"})
    output = result.stdout + result.stderr
    assert result.returncode == 1 and "Traceback" not in output, output[-3000:]
    assert f"{bad}: a truncated JPEG" in output
    run = out / "nerfvo"
    made = json.loads((run / "runtime_tracking.json").read_text())
    assert made["tracking_frames"] == 40 and made["finished"] is False
    frames, _, _ = read_pose_table(run / "keyframes.txt")
    assert len(frames) == made["keyframes"] >= 3  # the window's keyframes too, not only those already settled
    written = json.loads((out / "transforms.json").read_text())["frames"]
    assert len(written) == len(frames) and all((out / f["depth_file_path"]).is_file() for f in written)
