"""The keyframe store under concurrent insertion, pose overwrite and sampling; the dense stage's neighbour policy."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pytest
import torch

from nerfvo_method.dense.stage import DenseStage, DenseStageConfig
from nerfvo_method.frontend.keyframe_store import KeyframeStore, StoreClosed
from tracker.keyframe import Keyframe
from tracker.events import KeyframeEvent

H, W = 6, 8


def _keyframe(index: int, x: float = 0.0) -> Keyframe:
    image = np.full((H, W, 3), index, np.uint8)  # the colour says which keyframe a ray came from
    pose = np.eye(4)
    pose[0, 3] = x
    return Keyframe(index, float(index), image, np.array([8.0, 8.0, 4.0, 3.0]), pose, np.zeros((0, 2)), np.zeros(0))


def test_store_grows_and_takes_pose_overwrites_while_rays_are_sampled():
    store = KeyframeStore(capacity=40, height=H, width=W)
    done = threading.Event()
    sampled = threading.Event()  # the producer waits for one sample after each insertion: the two interleave
    errors = []

    def produce():
        try:
            for i in range(30):
                sampled.wait(timeout=5)
                sampled.clear()
                store.insert(_keyframe(i))
                # the window: the last three keyframes, moved by the tracker
                window = list(range(max(0, i - 2), i + 1))
                store.update_window(window, np.stack([_keyframe(j, x=100 * i + j).world_from_cam for j in window]))
            store.finish()
        except Exception as err:  # noqa: BLE001
            errors.append(err)
        finally:
            done.set()

    generator = torch.Generator().manual_seed(0)
    thread = threading.Thread(target=produce)
    assert store.wait_for(1, timeout=0) is False
    sampled.set()
    thread.start()
    assert store.wait_for(1, timeout=10)
    seen_counts = []
    while not done.is_set() or len(seen_counts) < 5:
        count = store.count
        sample = store.sample(64, generator)
        seen_counts.append(count)
        sampled.set()
        # each ray's colour is its slot's (slot i holds keyframe i), and only active slots are drawn
        assert torch.all(sample.rgb * 255 == sample.slot[:, None].float())
        assert int(sample.slot.max()) < store.count
    thread.join()
    assert not errors and store.count == 30 and store.finished
    poses, in_window, _ = store.poses()
    # keyframes that left the window kept the pose of their last window; the window's last update is in
    assert poses[0, 0, 3] == 100 * 2 + 0
    assert poses[27, 0, 3] == 100 * 29 + 27 and poses[29, 0, 3] == 100 * 29 + 29
    assert not in_window.any()  # the producer finished: nothing is in the tracker's window any more
    assert len(set(seen_counts)) > 1  # sampling went on while the store grew


def test_window_flags_follow_the_latest_window():
    store = KeyframeStore(capacity=5, height=H, width=W)
    for i in range(4):
        store.insert(_keyframe(i))
    version = store.poses()[2]
    assert store.update_window([2, 3, 7], np.stack([np.eye(4)] * 3)) == 0  # 7 is not inserted yet: skipped
    _, in_window, same = store.poses()
    assert in_window.tolist() == [False, False, True, True] and same == version  # no pose changed
    assert store.update_window([3], _keyframe(3, x=1.0).world_from_cam[None]) == 1
    assert store.poses()[2] > version


def test_store_rejects_overflow_duplicates_and_other_sizes():
    store = KeyframeStore(capacity=2, height=H, width=W)
    store.insert(_keyframe(0))
    with pytest.raises(ValueError, match="already"):
        store.insert(_keyframe(0))
    store.insert(_keyframe(1))
    with pytest.raises(ValueError, match="full"):
        store.insert(_keyframe(2))
    other = Keyframe(5, 5.0, np.zeros((H + 1, W, 3), np.uint8), np.ones(4), np.eye(4), np.zeros((0, 2)), np.zeros(0))
    with pytest.raises(ValueError, match="image"):
        KeyframeStore(3, H, W).insert(other)


def test_a_failed_producer_wakes_the_waiting_reader():
    store = KeyframeStore(capacity=3, height=H, width=W)
    threading.Timer(0.2, store.fail, args=(RuntimeError("frame 7: corrupt"),)).start()
    with pytest.raises(StoreClosed, match="frame 7: corrupt"):
        store.wait_for(2, timeout=10)


def test_a_prior_computed_again_replaces_the_old_one_in_the_buffers_that_rays_read():
    from nerfvo_method.dense.priors import DensePrior

    def prior(depth: float) -> DensePrior:
        normal = np.zeros((H, W, 3), np.float32)
        normal[..., 2] = -1
        return DensePrior(np.full((H, W), depth, np.float32), np.ones((H, W), bool), normal, np.ones((H, W), bool))

    store = KeyframeStore(capacity=3, height=H, width=W)
    store.insert(replace(_keyframe(4), prior=prior(2.0)))
    assert store.replace_prior(4, prior(3.0), np.array([3.0]))
    assert np.all(store.prior(0).depth == 3.0) and store.keyframes[0].patch_depth.tolist() == [3.0]
    sample = store.sample(16, torch.Generator().manual_seed(0))
    assert torch.all(sample.depth == 3.0) and torch.all(sample.depth_mask)
    assert not store.replace_prior(5, prior(1.0), np.array([1.0]))  # not in the store


def _event(k: int) -> KeyframeEvent:
    image = np.zeros((H, W, 3), np.uint8)
    pose = np.eye(4)
    pose[2, 3] = k
    return KeyframeEvent(k, float(k), image, np.array([8.0, 8.0, 4.0, 3.0]), pose, np.array([[4.0, 3.0]]),
                         np.array([2.0]), window_frame_indices=np.array([k]), window_world_from_cam=pose[None])


def test_multi_view_stereo_waits_for_newer_neighbours_and_the_others_do_not():
    mvs = DenseStage(DenseStageConfig(backend="mvs", neighbours=4))
    ready = []
    for k in (0, 5, 9, 14):
        mvs.add(_event(k))
        ready.append(mvs.ready())
    assert ready == [[], [], [0], [5]]  # two newer keyframes first
    assert mvs.ready(final=True) == [9, 14]
    sparse = DenseStage(DenseStageConfig(backend="sparse"))
    sparse.add(_event(3))
    assert sparse.ready() == [3]


def _event_at(k: int, z: float) -> KeyframeEvent:
    """A keyframe whose camera centre is at depth z along the optical axis, its one patch 1 unit deep."""
    event = _event(k)
    pose = np.eye(4)
    pose[2, 3] = z
    return replace(event, patch_depth=np.array([1.0]), window_world_from_cam=pose[None])


def test_stereo_neighbours_are_chosen_by_baseline_then_time():
    """DPVO's initialisation keeps its first frames as keyframes a few frames apart: their stereo partners must be
    keyframes that add a baseline, and each chosen partner must add one of its own."""
    stage = DenseStage(DenseStageConfig(backend="mvs", neighbours=4, min_baseline=0.02))
    for k, z in [(0, 0.0), (1, 0.001), (2, 0.002), (3, 0.003), (4, 0.004), (20, 0.05), (41, 0.10)]:
        stage.add(_event_at(k, z))
    assert stage.neighbours(0) == [20, 41]  # never its clustered neighbours 1-4
    # Keyframe 20: the nearest in time, 4, then not 3, 2, 1, 0 (within 2 % of 4) but 41; then the rest by time.
    assert stage.neighbours(20) == [4, 41, 3, 2]
    nearest = DenseStage(DenseStageConfig(backend="mvs", neighbours=4, min_baseline=0.0))
    for k, z in [(0, 0.0), (1, 0.001), (2, 0.002), (3, 0.003), (4, 0.004), (20, 0.05)]:
        nearest.add(_event_at(k, z))
    assert nearest.neighbours(0) == [1, 2, 3, 4] and nearest.neighbours(20) == [4, 3, 2, 1]  # the old rule
    paused = DenseStage(DenseStageConfig(backend="mvs", neighbours=2, min_baseline=0.5))
    for k in range(5):
        paused.add(_event_at(k, 0.01 * k * k))  # all within 0.5 of each other
    assert paused.neighbours(1) == [4, 3]  # then the farthest (0.15 and 0.08 away), not 0 and 2 (0.01, 0.03)


def test_a_prior_computed_before_far_keyframes_arrive_is_computed_again_once_they_have():
    """Mapping starts on the first keyframes' priors (two newer keyframes, whatever their baseline); those priors
    are provisional and are computed again when two keyframes at the baseline have arrived."""
    stage = DenseStage(DenseStageConfig(backend="mvs", neighbours=4, min_baseline=0.02))
    computed, upgrades = [], []
    for k, z in [(0, 0.0), (1, 0.001), (2, 0.002), (3, 0.003), (4, 0.004), (20, 0.05), (41, 0.10)]:
        stage.add(_event_at(k, z))
        for j in stage.ready():
            stage.prior(j)
            computed.append(j)
        upgrades.append(stage.upgrades())
    assert computed == [0, 1, 2, 3, 4]  # as soon as two newer keyframes exist
    assert stage.matched[0] == [2, 1] and stage.matched[4] == [20, 41]  # 0: the farthest then known; 4: far ones
    assert upgrades == [[], [], [], [], [], [], [0, 1, 2, 3]]  # 4 was matched against 20 and 41 already
    for j in upgrades[-1]:
        stage.prior(j)
    assert stage.matched[0] == [20, 41] and stage.upgrades() == [] and not stage.provisional
    ended = DenseStage(DenseStageConfig(backend="mvs", neighbours=4, min_baseline=0.02))
    for k, z in [(0, 0.0), (1, 0.001), (2, 0.002), (3, 0.05)]:
        ended.add(_event_at(k, z))
        for j in ended.ready():
            ended.prior(j)
    assert ended.matched == {0: [2, 1], 1: [3]} and ended.provisional == {0, 1}
    assert ended.upgrades() == []  # one far keyframe (3) of the two needed
    assert ended.upgrades(final=True) == [0]  # at the end, with what there is: 0 now sees 3; 1 saw it already
    assert ended.provisional == {0}
    assert DenseStage(DenseStageConfig(backend="mvs", min_baseline=0.0)).upgrades(final=True) == []


def test_a_keyframe_without_neighbours_or_patch_depths_falls_back_with_a_logged_reason(caplog):
    import logging

    alone = DenseStage(DenseStageConfig(backend="mvs", neighbours=4))
    alone.add(_event(0))
    with caplog.at_level(logging.WARNING, logger="nerfvo.geometry"):
        (k,) = alone.ready(final=True)
        prior = alone.prior(k)
    assert prior is not None and prior.depth_confidence.sum() > 0  # the patch depths alone
    assert "keyframe 0: no neighbouring keyframe" in caplog.text and "patch depths alone" in caplog.text
    blind = DenseStage(DenseStageConfig(backend="mvs", neighbours=4))
    for k in (0, 1, 2):
        event = _event(k)
        blind.add(KeyframeEvent(**{**event.__dict__, "patch_depth": np.array([np.nan])}))
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="nerfvo.geometry"):
        assert blind.prior(0) is None
    assert "no patch has a depth" in caplog.text


def test_a_prior_is_rescaled_when_the_window_moves_its_patch_depths():
    """The tracker's window keeps changing a secured keyframe's patch depths: its prior follows in scale."""
    stage = DenseStage(DenseStageConfig(backend="sparse", realign_tolerance=0.01))
    stage.add(_event(0))
    prior = stage.prior(0)
    assert prior is not None and np.isclose(prior.depth[3, 4], 2.0)
    store = KeyframeStore(capacity=3, height=H, width=W)
    store.insert(Keyframe(0, 0.0, np.zeros((H, W, 3), np.uint8), np.array([8.0, 8.0, 4.0, 3.0]), np.eye(4),
                          np.array([[4.0, 3.0]]), np.array([2.0]), prior))

    def window_event(k, depths):
        e = _event(k)
        return KeyframeEvent(**{**e.__dict__, "window_frame_indices": np.array([0, k]),
                                "window_world_from_cam": np.stack([np.eye(4), e.window_world_from_cam[0]]),
                                "window_patch_depth": np.array([[depths], [2.0]])})

    stage.add(window_event(1, 2.01))  # within the tolerance: nothing to do
    assert stage.rescales([0, 1]) == []
    stage.add(window_event(2, 1.6))
    (k, factor, patch_depth), = stage.rescales([0, 2])  # keyframe 2 has no prior yet: not rescaled
    assert k == 0 and np.isclose(factor, 0.8) and np.allclose(patch_depth, [1.6])
    assert stage.rescales([0]) == []  # its new footing is recorded
    assert store.rescale_prior_depth(0, factor, patch_depth)
    assert np.isclose(store.prior(0).depth[3, 4], 1.6)
    assert np.allclose(store.keyframes[0].patch_depth, [1.6])
    sample = store.sample(4000, torch.Generator().manual_seed(0))
    hit = (sample.y == 3) & (sample.x == 4)
    assert hit.any() and torch.allclose(sample.depth[hit], torch.tensor(1.6))
    assert not store.rescale_prior_depth(7, 0.5, patch_depth)  # not in the store
