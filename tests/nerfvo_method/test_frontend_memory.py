"""The front end without a trainer holds no keyframe pixels: a store without pixels, the dense stage reading old
keyframes' images back from their files, a prior rescaled in its file, and the keyframes read back one at a time."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pytest

from nerfvo_method.dataset_export import KeyframeDigest, patch_points
from nerfvo_method.dense import registry
from nerfvo_method.dense import stage as stage_module
from nerfvo_method.dense.backend import PriorBackend
from nerfvo_method.dense.priors import DensePrior
from nerfvo_method.dense.stage import DenseStage, DenseStageConfig
from nerfvo_method.frontend import keyframe_files
from nerfvo_method.frontend.keyframe_files import KeyframeWriter, iter_keyframes, read_keyframe, read_keyframes
from nerfvo_method.frontend.keyframe_store import KeyframeStore
from nerfvo_method.manhattan import scene_planes
from tracker.events import KeyframeEvent
from tracker.keyframe import NO_IMAGE, Keyframe

H, W = 12, 16


def _prior(rng, depth: float = 2.0) -> DensePrior:
    normal = rng.normal(size=(H, W, 3))
    return DensePrior(np.full((H, W), depth, np.float32), rng.random((H, W)) > 0.2,
                      (normal / np.linalg.norm(normal, axis=2, keepdims=True)).astype(np.float32),
                      rng.random((H, W)) > 0.4)


def _keyframe(k: int, rng, prior: bool = True) -> Keyframe:
    pose = np.eye(4)
    pose[:3, 3] = rng.normal(size=3)
    return Keyframe(k, 0.1 * k, rng.integers(0, 256, (H, W, 3), dtype=np.uint8), np.array([20.0, 20.0, 7.5, 5.5]),
                    pose, rng.uniform(0, 12, (5, 2)), rng.uniform(1, 3, 5), _prior(rng) if prior else None)


def test_a_store_without_pixels_keeps_poses_and_patches_and_refuses_pixel_reads():
    rng = np.random.default_rng(0)
    store = KeyframeStore(capacity=10, height=H, width=W, pixels=False)
    keyframes = [_keyframe(k, rng) for k in (0, 4, 9)]
    for keyframe in keyframes:
        store.insert(keyframe)
    assert store.images.numel() == store.depth.numel() == store.normal_cam.numel() == 0
    poses, _, _ = store.poses()
    assert np.array_equal(poses, np.stack([k.world_from_cam for k in keyframes]))
    assert all(k.image is NO_IMAGE and k.prior is None for k in store.keyframes)
    assert store.rescale_prior_depth(4, 1.5, np.full(5, 2.0))
    assert np.array_equal(store.keyframes[1].patch_depth, np.full(5, 2.0))
    assert store.replace_prior(9, _prior(rng), np.full(5, 3.0))
    assert np.array_equal(store.keyframes[2].patch_depth, np.full(5, 3.0))
    import torch

    for read in (lambda: store.sample(4, torch.Generator()), lambda: store.image(0), lambda: store.prior(0)):
        with pytest.raises(RuntimeError, match="no pixels"):
            read()


def _event(k: int, rng) -> KeyframeEvent:
    pose = np.eye(4)
    pose[0, 3] = 0.1 * k
    return KeyframeEvent(k, float(k), rng.integers(0, 256, (H, W, 3), dtype=np.uint8), np.array([20.0, 20.0, 7.5, 5.5]),
                         pose, np.array([[7.0, 5.0]]), np.array([2.0]), window_frame_indices=np.array([k]),
                         window_world_from_cam=pose[None])


def test_the_dense_stage_reads_forgotten_images_back_for_stereo(monkeypatch):
    """Past IMAGES_KEPT keyframes that have their prior, the stage drops their images; a later prior matched against
    one of them gets its image back through the reader, exactly."""
    seen = {}

    def compute(keyframe, inputs):
        seen[keyframe.frame_index] = {n.frame_index: n.image.copy() for n in inputs.neighbours}
        return DensePrior(np.ones((H, W), np.float32), np.ones((H, W), bool), np.zeros((H, W, 3), np.float32),
                          np.zeros((H, W), bool))

    monkeypatch.setitem(registry.BACKENDS, "flat", PriorBackend(name="flat", compute=compute, needs_neighbours=True,
                                                                default_alignment="min-max"))
    monkeypatch.setattr(stage_module, "IMAGES_KEPT", 2)
    rng = np.random.default_rng(1)
    events = {k: _event(k, rng) for k in range(0, 60, 10)}
    stage = DenseStage(DenseStageConfig(backend="flat", neighbours=6))  # every other keyframe is a neighbour
    reads = []

    def reload(k):
        reads.append(k)
        return events[k].image

    for k, event in events.items():
        stage.add(event)
        for ready in stage.ready():
            stage.prior(ready)
        stage.forget_images(reload)
    held = [k for k, e in stage.events.items() if e.image.size]
    assert len(held) <= 2 + len(stage.pending) and 0 not in held
    for k in stage.ready(final=True):
        stage.prior(k)
    assert reads and set(reads) <= set(events)
    for k, neighbours in seen.items():
        for j, image in neighbours.items():
            assert np.array_equal(image, events[j].image), (k, j)


def test_a_rescale_in_the_file_moves_its_depth_and_patch_depths(tmp_path):
    rng = np.random.default_rng(2)
    keyframe = _keyframe(7, rng)
    writer = KeyframeWriter(tmp_path)
    writer.write(keyframe)
    writer.rescale_depth(7, 1.25, np.full(5, 4.0))
    read = read_keyframe(tmp_path, 7, keyframe.world_from_cam)
    assert np.allclose(read.prior.depth, 2.5, rtol=1e-3)
    assert np.array_equal(read.patch_depth, np.full(5, 4.0))
    assert np.array_equal(read.image, keyframe.image)
    assert np.array_equal(read.prior.normal_confidence, keyframe.prior.normal_confidence)
    writer.write(replace(keyframe, image=NO_IMAGE, prior=_prior(rng, 5.0)), image=False)  # the .npz alone
    read = read_keyframe(tmp_path, 7, keyframe.world_from_cam)
    assert np.all(read.prior.depth == 5.0) and np.array_equal(read.image, keyframe.image)


def test_keyframes_are_read_one_at_a_time_with_a_bounded_read_ahead(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    keyframes = [_keyframe(k, rng) for k in (2, 5, 6, 11, 12, 20, 31)]
    writer = KeyframeWriter(tmp_path)
    for keyframe in keyframes:
        writer.write(keyframe)
    writer.write_poses(np.array([k.frame_index for k in keyframes]), np.zeros(7),
                       np.stack([k.world_from_cam for k in keyframes]))
    started, lock = [], threading.Lock()
    real = keyframe_files.read_keyframe

    def counted(*args):
        with lock:
            started.append(args[1])
        return real(*args)

    monkeypatch.setattr(keyframe_files, "read_keyframe", counted)
    yielded = 0
    for keyframe, wrote in zip(iter_keyframes(tmp_path, ahead=2), keyframes, strict=True):
        yielded += 1
        assert keyframe.frame_index == wrote.frame_index and np.array_equal(keyframe.image, wrote.image)
        assert len(started) <= yielded + 1  # never more than `ahead` read and not yet taken
    assert [k.frame_index for k in read_keyframes(tmp_path)] == [k.frame_index for k in keyframes]


def test_the_digest_of_keyframes_is_what_the_whole_list_gives():
    rng = np.random.default_rng(4)
    keyframes = [_keyframe(k, rng) for k in range(6)]
    digest = KeyframeDigest.of(iter(keyframes))
    assert digest.count == 6 and digest.with_depth
    # every confident normal (fewer than the 4000 drawn per keyframe), turned into the world
    expected_normals = np.concatenate([k.prior.normal[k.prior.normal_confidence].astype(np.float64)
                                       @ k.world_from_cam[:3, :3].T for k in keyframes])
    assert np.allclose(digest.planes.normals(), expected_normals)
    assert np.allclose(digest.planes.frame().rotation, scene_planes(keyframes).rotation)
    assert digest.planes.frame() is digest.planes.frame()  # computed once for the front end and the dataset
    points, colours = digest.cloud()
    expected = [patch_points(k) for k in keyframes]
    assert np.array_equal(points, np.concatenate([p for p, _ in expected]))
    assert np.array_equal(colours, np.concatenate([c for _, c in expected]))
    without = KeyframeDigest.of([*keyframes[:3], _keyframe(9, rng, prior=False)])
    assert not without.with_depth and without.planes.normals() is None
    assert KeyframeDigest.of([]) is None


def test_the_background_writer_keeps_the_order_asked_and_raises_a_failed_write(tmp_path, monkeypatch):
    """A read of a keyframe's image waits for its write; the pose table follows the files written before it; a
    write that failed is raised by `flush`, naming the file."""
    import time

    rng = np.random.default_rng(5)
    keyframes = [_keyframe(k, rng) for k in (3, 8)]
    real_save = keyframe_files.save_npz

    def slow_save(path, arrays, *args):
        time.sleep(0.6)
        real_save(path, arrays, *args)

    monkeypatch.setattr(keyframe_files, "save_npz", slow_save)
    writer = KeyframeWriter(tmp_path, background=True, in_flight=2)
    for keyframe in keyframes:
        writer.write(keyframe)
    writer.write_poses(np.array([3, 8]), np.zeros(2), np.stack([k.world_from_cam for k in keyframes]))
    assert not (tmp_path / "keyframes.txt").exists()  # still behind the slow .npz writes
    assert np.array_equal(writer.read_image(8), keyframes[1].image)
    writer.flush()
    assert [k.frame_index for k in read_keyframes(tmp_path)] == [3, 8]
    monkeypatch.setattr(keyframe_files.cv2, "imwrite", lambda *args: False)
    writer.write(_keyframe(12, rng))
    with pytest.raises(OSError, match="000012.png"):
        writer.flush()
