"""Mapping while the tracker streams keyframes in: a 40-frame generated sequence through the real pipeline."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def sequence40(tmp_path_factory):
    from dataparsers.synthetic.writer import generate_sequence

    return generate_sequence(tmp_path_factory.mktemp("s40") / "seq", num_frames=40, width=64, height=48, seed=3)


def _pipeline(data, run_dir, fps=None, resize=None, mvs_min_baseline=None, **dataparser):
    from nerfvo_method.method import build_method
    from nerfvo_method.profiles import apply_cpu_profile

    config = build_method().config
    apply_cpu_profile(config)
    datamanager = config.pipeline.datamanager
    datamanager.dataparser.data = data
    datamanager.dataparser.run_dir = run_dir
    datamanager.dataparser.resize = resize
    for name, value in dataparser.items():
        assert hasattr(datamanager.dataparser, name), name
        setattr(datamanager.dataparser, name, value)
    if mvs_min_baseline is not None:
        datamanager.dense.min_baseline = mvs_min_baseline
    datamanager.train_num_rays_per_batch = 128
    datamanager.fps = fps
    return config.pipeline.setup(device="cpu", test_mode="val")


def test_training_runs_while_keyframes_stream_in(sequence40, tmp_path):
    from tracker.trajectory_io import read_tum

    pipeline = _pipeline(sequence40, tmp_path, fps=10)  # a 10 Hz camera: the sequence lasts 4 s
    datamanager = pipeline.datamanager
    frontend = datamanager.frontend
    assert frontend is not None and datamanager.store.count >= 3 and not frontend.done.is_set()
    pipeline.train()
    optimizer = torch.optim.Adam(pipeline.parameters(), lr=1e-3)
    counts, frozen_seen = [], False
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        # (done is read before the iteration: the stream's last keyframes are inserted just before it is set, so
        # only an iteration that starts after it is sure to count them all)
        finished = frontend.done.is_set()
        _, losses, _ = pipeline.get_train_loss_dict(len(counts))
        optimizer.zero_grad()
        sum(losses.values()).backward()
        optimizer.step()
        counts.append(datamanager.store.count)
        _, in_window, _ = datamanager.store.poses()
        trainable = pipeline.model.trainable_cameras[: len(in_window)]
        assert not trainable[0] and not torch.any(trainable & torch.from_numpy(in_window))
        frozen_seen |= bool(in_window.any())
        if finished and len(counts) >= 5:
            break
    datamanager.finish(60)
    assert frontend.done.is_set() and frontend.error is None
    assert counts[-1] == datamanager.store.count
    # a render's average appearance is over the filled slots (fewer than the store's, one per frame)
    assert int(pipeline.model.field.embedding_appearance.filled) == counts[-1] < datamanager.store.capacity
    assert min(counts) < counts[-1]  # keyframes arrived while training went on
    assert frozen_seen  # keyframes in the tracker's window were held at its poses meanwhile
    # once the stream ended, every keyframe but the gauge is refined
    pipeline.get_train_loss_dict(len(counts))
    assert pipeline.model.trainable_cameras[1 : datamanager.store.count].all()
    # the cameras follow the store's poses (the tracker's last word), taken into the NeRF's world
    poses, _, _ = datamanager.store.poses()
    cameras = datamanager.keyframe_cameras()
    from nerfvo_method.conventions import opencv_to_nerfstudio

    expected = opencv_to_nerfstudio(datamanager.scene_transform.poses_to_nerf(poses))[:, :3, :4]
    assert np.allclose(cameras.camera_to_worlds.numpy(), expected, atol=1e-5)
    pipeline.write_refined_trajectory(tmp_path)
    t_tracked, tracked = read_tum(tmp_path / "trajectory_tracking.txt")
    t_refined, refined = read_tum(tmp_path / "trajectory_refined.txt")
    assert len(tracked) == len(refined) == 40 and np.array_equal(t_tracked, t_refined)
    # the keyframes are in the run directory, and the store's poses are the tracker's final ones
    frames = datamanager.keyframe_positions()
    assert len(list((tmp_path / "keyframes").glob("*.png"))) == len(frames)
    assert np.allclose(poses[:, :3, 3], tracked[frames, :3, 3], atol=1e-6)


def test_a_run_directory_replays_into_the_same_store(sequence40, tmp_path):
    pipeline = _pipeline(sequence40, tmp_path, mvs_min_baseline=0.02)  # (the files of recomputed priors too)
    pipeline.datamanager.finish(60)
    live = pipeline.datamanager.store
    # the window moved some secured keyframes' patch depths, and their priors followed (the files too: below)
    assert pipeline.datamanager.frontend.priors_rescaled > 0
    # the first keyframes' priors were computed again once keyframes with a baseline had come (the files too)
    assert pipeline.datamanager.frontend.priors_recomputed > 0
    replay = _pipeline(sequence40, tmp_path).datamanager  # keyframes on disk: no tracking this time
    assert replay.frontend is None and replay.train_dataparser_outputs.metadata["mode"] == "replay"
    k = live.count
    assert replay.store.count == k and np.array_equal(replay.store.frame_index[:k], live.frame_index[:k])
    assert np.allclose(replay.store.world_from_cam[:k], live.world_from_cam[:k], atol=1e-6)
    assert torch.equal(replay.store.images[:k], live.images[:k])
    assert torch.allclose(replay.store.depth[:k], live.depth[:k], rtol=1e-3, atol=1e-3)  # stored as float16
    assert len(replay.train_dataset) == k  # ns-viewer / ns-export see the keyframes only
    assert pipeline.model.num_train_data == 40 == _pipeline(sequence40, tmp_path).model.num_train_data
    # the same run read at another size: one error naming a keyframe file, not a failure inside the store
    from dataparsers.stream import DataError

    with pytest.raises(DataError, match=r"keyframes/\d{6}\.png: a 64x48 keyframe, but the frames are read at 32x24"):
        _pipeline(sequence40, tmp_path, resize=(32, 24))


def test_a_frame_that_fails_mid_stream_stops_training_with_its_error(sequence40, tmp_path, monkeypatch):
    from nerfvo_method.dataparser import NerfVODataParserConfig
    from gated_stream import GatedStream
    from nerfvo_method.frontend.relay import FrontendError
    from tracker.trajectory_io import read_tum

    seq = tmp_path / "seq"
    shutil.copytree(sequence40, seq)
    (seq / "results" / "frame000030.jpg").write_bytes(b"not a jpeg")
    # the tracker holds frame 30 until mapping has started, so the failure comes mid-stream whatever the load
    gate = tmp_path / "gate"
    opened = NerfVODataParserConfig.open
    monkeypatch.setattr(NerfVODataParserConfig, "open",
                        lambda self: GatedStream(**vars(opened(self)), gate_index=30, gate=gate))
    pipeline = _pipeline(seq, tmp_path / "run")
    assert pipeline.datamanager.store.count >= 3  # mapping has its first keyframes; the tracker waits at frame 30
    pipeline.train()
    pipeline.get_train_loss_dict(0)
    gate.touch()
    with pytest.raises(FrontendError, match="frame000030.jpg"):
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            pipeline.get_train_loss_dict(0)
    _, tracked = read_tum(tmp_path / "run" / "trajectory_tracking.txt")
    assert len(tracked) == 30  # every frame before the bad one was kept
    import json

    runtime = json.loads((tmp_path / "run" / "runtime_tracking.json").read_text())  # kept for a failed run too
    assert runtime["tracking_frames"] == 30 and runtime["finished"] is False
