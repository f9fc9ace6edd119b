"""The run directory's keyframe files: what `KeyframeWriter` writes, `read_keyframes` gives back."""

from __future__ import annotations

import numpy as np

from nerfvo_method.dense.priors import DensePrior
from nerfvo_method.frontend.keyframe_files import KeyframeWriter, read_keyframes
from tracker.keyframe import Keyframe


def _keyframe(k: int, rng, with_prior: bool) -> Keyframe:
    h, w = 24, 32
    pose = np.eye(4)
    pose[:3, 3] = rng.normal(size=3)
    prior = None
    if with_prior:
        normal = rng.normal(size=(h, w, 3))
        prior = DensePrior(rng.uniform(0.5, 4.0, (h, w)).astype(np.float32), rng.random((h, w)) > 0.3,
                           (normal / np.linalg.norm(normal, axis=2, keepdims=True)).astype(np.float32),
                           rng.random((h, w)) > 0.5)
    return Keyframe(k, 0.5 * k, rng.integers(0, 256, (h, w, 3), dtype=np.uint8), np.array([30.0, 31.0, 15.5, 11.5]),
                    pose, rng.uniform(0, 30, (12, 2)), rng.uniform(1, 3, 12), prior)


def test_keyframes_read_back_as_written(tmp_path):
    """Image, intrinsics, patches exactly; the prior's depth and normals at float16, its confidences exactly; a
    keyframe without a prior reads back without one."""
    rng = np.random.default_rng(0)
    keyframes = [_keyframe(3, rng, True), _keyframe(8, rng, False)]
    writer = KeyframeWriter(tmp_path)
    for keyframe in keyframes:
        writer.write(keyframe)
    writer.write_poses(np.array([3, 8]), np.array([1.5, 4.0]), np.stack([k.world_from_cam for k in keyframes]))
    for wrote, read in zip(keyframes, read_keyframes(tmp_path), strict=True):
        assert (read.frame_index, read.timestamp) == (wrote.frame_index, wrote.timestamp)
        assert np.array_equal(read.image, wrote.image) and np.array_equal(read.intrinsics, wrote.intrinsics)
        assert np.array_equal(read.patch_uv, wrote.patch_uv) and np.array_equal(read.patch_depth, wrote.patch_depth)
        assert np.allclose(read.world_from_cam, wrote.world_from_cam, atol=1e-8)
        if wrote.prior is None:
            assert read.prior is None
            continue
        assert np.allclose(read.prior.depth, wrote.prior.depth, rtol=1e-3)
        assert np.allclose(read.prior.normal, wrote.prior.normal, atol=1e-3)
        assert np.array_equal(read.prior.depth_confidence, wrote.prior.depth_confidence)
        assert np.array_equal(read.prior.normal_confidence, wrote.prior.normal_confidence)


def test_many_keyframes_read_back_in_slot_order_and_a_missing_file_is_named(tmp_path):
    """The files are read on several threads: the keyframes still come back in the table's slot order (not the
    stream's), and the first missing or broken file in that order is the one the error names."""
    import pytest

    rng = np.random.default_rng(1)
    keyframes = [_keyframe(k, rng, k % 2 == 0) for k in (9, 2, 14, 5, 11, 0, 7)]
    writer = KeyframeWriter(tmp_path)
    for keyframe in keyframes:
        writer.write(keyframe)
    writer.write_poses(np.array([k.frame_index for k in keyframes]), np.array([k.timestamp for k in keyframes]),
                       np.stack([k.world_from_cam for k in keyframes]))
    read = read_keyframes(tmp_path)
    assert [k.frame_index for k in read] == [9, 2, 14, 5, 11, 0, 7]
    assert all(np.array_equal(r.image, w.image) for r, w in zip(read, keyframes))
    (tmp_path / "keyframes" / "000011.png").unlink()
    (tmp_path / "keyframes" / "000007.npz").write_bytes(b"not an archive")
    with pytest.raises(ValueError, match="000011.png: missing or unreadable keyframe image"):
        read_keyframes(tmp_path)
    (tmp_path / "keyframes" / "000005.npz").write_bytes(b"not an archive")
    with pytest.raises(ValueError, match="000005.npz"):
        read_keyframes(tmp_path)
