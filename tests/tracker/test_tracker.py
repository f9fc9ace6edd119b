from __future__ import annotations

import logging
import shutil

import cv2
import numpy as np
import pytest
import torch

from conftest import run_command
from dataparsers.detect import open_stream
from tracker.config import TrackerConfig
from tracker.events import KeyframeEvent
from tracker.tracker import Tracker
from tracker.trajectory_error import ate

ATE_BOUND_60 = 0.02
"""Metres: ATE bound on the 60-frame generated sequence (measured about 3 mm; the path is about 0.35 m long)."""


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    from dataparsers.synthetic.writer import generate_sequence

    return open_stream(generate_sequence(tmp_path_factory.mktemp("trk") / "seq", 200, 160, 120, seed=1))


def _track(stream, indices, **config):
    tracker = Tracker(TrackerConfig(**config), stream.intrinsics.as_array())
    events = []
    for i in indices:
        events += tracker(float(i), stream.image(i))
    trajectory, last = tracker.terminate()
    return trajectory, events + last


def test_sixty_frames_ate_below_bound(sequence):
    trajectory, events = _track(sequence, range(60), keyframe_threshold=2.0)
    assert len(trajectory.timestamps) == 60 and not trajectory.lost.any()
    assert ate(trajectory.world_from_cam, sequence.gt_poses()[:60]).rmse < ATE_BOUND_60
    keyframe_events = [e for e in events if isinstance(e, KeyframeEvent)]
    assert keyframe_events and all(e.patch_uv.shape == (96, 2) for e in keyframe_events)
    assert [e.frame_index for e in keyframe_events] == sorted({e.frame_index for e in keyframe_events})
    last = keyframe_events[-1]
    assert last.window_world_from_cam.shape == (len(last.window_frame_indices), 4, 4)
    assert np.all(last.patch_depth > 0)


def test_keyframe_rule_removes_under_slow_motion_and_keeps_under_fast(sequence):
    slow, _ = _track(sequence, range(0, 40), keyframe_threshold=1.5)
    fast, _ = _track(sequence, range(0, 200, 5), keyframe_threshold=1.5)
    assert slow.keyframe.mean() < 0.6
    assert fast.keyframe.mean() > 0.75 and fast.keyframe.mean() > slow.keyframe.mean() + 0.3
    # Removed frames keep a pose: the trajectory covers every frame, and it is still accurate.
    assert len(slow.world_from_cam) == 40
    assert ate(slow.world_from_cam, sequence.gt_poses()[:40]).rmse < ATE_BOUND_60


@pytest.mark.parametrize("start", ["static", "textureless"])
def test_static_or_textureless_start_does_not_crash(sequence, start):
    tracker = Tracker(TrackerConfig(keyframe_threshold=2.0), sequence.intrinsics.as_array())
    first = sequence.image(0)
    blank = np.full_like(first, 128)
    for i in range(10):
        tracker(float(i), first if start == "static" else blank)
    for i in range(10, 40):
        tracker(float(i), sequence.image(i - 10))
    trajectory, _ = tracker.terminate()
    assert len(trajectory.world_from_cam) == 40 and np.isfinite(trajectory.world_from_cam).all()
    # Frames 10.. are the sequence's frames 0..29.
    assert ate(trajectory.world_from_cam[10:], sequence.gt_poses()[:30]).rmse < 0.03


def test_frames_of_changing_size_are_refused(sequence):
    tracker = Tracker(TrackerConfig(), sequence.intrinsics.as_array())
    tracker(0.0, sequence.image(0))
    with pytest.raises(ValueError, match="differs from the first frame"):
        tracker(1.0, sequence.image(1)[:100])


def test_cli_writes_tum_and_reports_ate(sequence, tmp_path):
    out = tmp_path / "traj.txt"
    result = run_command(["nerfvo-track", str(sequence.root), "--out", str(out), "--gt", "--plot",
                          str(tmp_path / "t.png"), "--end", "40", "--tracker.keyframe-threshold", "2"], cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    rows = np.loadtxt(out)
    assert rows.shape == (40, 8)
    assert np.allclose(rows[:, 0], np.arange(40))  # the dataset's frame numbers
    assert np.allclose(np.linalg.norm(rows[:, 4:], axis=1), 1.0)  # qx qy qz qw, unit
    assert np.allclose(rows[0, 1:], [0, 0, 0, 0, 0, 0, 1])  # the first camera is the world (qw last)
    assert "ATE RMSE" in result.stdout and (tmp_path / "t.png").stat().st_size > 1000
    assert "fps" in result.stdout


def test_cli_bad_input(sequence, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(20):
        cv2.imwrite(str(folder / f"{i:04d}.png"), sequence.image(i)[..., ::-1])
    (folder / "calib.txt").write_text("100 100 80\n")
    result = run_command(["nerfvo-track", str(folder), "--out", str(tmp_path / "a.txt")], cwd=tmp_path)
    assert result.returncode != 0 and "calib.txt: expected 4 or 8 or 9 numbers, found 3" in result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    (folder / "calib.txt").write_text("144 144 79.5 59.5\n")
    few = tmp_path / "few"
    shutil.copytree(folder, few)
    for p in sorted(few.glob("*.png"))[5:]:
        p.unlink()
    result = run_command(["nerfvo-track", str(few), "--out", str(tmp_path / "b.txt")], cwd=tmp_path)
    assert result.returncode != 0 and "fewer than the 8" in result.stderr
    (folder / "0015.png").write_bytes(b"broken")
    out = tmp_path / "c.txt"
    result = run_command(["nerfvo-track", str(folder), "--out", str(out)], cwd=tmp_path)
    assert result.returncode != 0 and "0015.png: unreadable or corrupt" in result.stderr
    assert np.loadtxt(out).shape == (15, 8)  # the poses computed before the bad frame were written


def test_interpolated_pose_follows_rotation_and_centre():
    from scipy.spatial.transform import Rotation

    from tracker.trajectory_io import interpolate_world_from_cam

    a, b = np.eye(4), np.eye(4)
    b[:3, :3] = Rotation.from_rotvec([0.0, 0.6, 0.0]).as_matrix()
    b[:3, 3] = [1.0, -2.0, 0.5]
    np.testing.assert_allclose(interpolate_world_from_cam(a, b, 0.0), a, atol=1e-12)
    np.testing.assert_allclose(interpolate_world_from_cam(a, b, 1.0), b, atol=1e-12)
    quarter = interpolate_world_from_cam(a, b, 0.25)
    np.testing.assert_allclose(quarter[:3, 3], [0.25, -0.5, 0.125], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_matrix(quarter[:3, :3]).as_rotvec(), [0.0, 0.15, 0.0], atol=1e-12)
    # batched: one fraction per pose pair
    both = interpolate_world_from_cam(np.stack([a, b]), np.stack([b, a]), np.array([0.25, 1.0]))
    np.testing.assert_allclose(both, np.stack([quarter, a]), atol=1e-12)
    # against scipy's Slerp on random pairs, half turns included
    from scipy.spatial.transform import Slerp

    rng = np.random.default_rng(0)
    ra = Rotation.random(50, random_state=1)
    rb = ra * Rotation.from_rotvec(rng.normal(size=(50, 3)) * np.r_[np.full(45, 0.5), np.full(5, 1e-3)][:, None])
    rb = Rotation.concatenate([rb, ra[:3] * Rotation.from_rotvec([[np.pi - 1e-3, 0, 0], [0, np.pi, 0], [0, 0, 0]])])
    ra = Rotation.concatenate([ra, ra[:3]])
    poses_a, poses_b = np.tile(np.eye(4), (53, 1, 1)), np.tile(np.eye(4), (53, 1, 1))
    poses_a[:, :3, :3], poses_b[:, :3, :3] = ra.as_matrix(), rb.as_matrix()
    fractions = rng.uniform(0, 1, 53)
    ours = interpolate_world_from_cam(poses_a, poses_b, fractions)[:, :3, :3]
    for k in range(53):
        if k == 51:  # an exact half turn: both ways round are the shorter one
            continue
        expected = Slerp([0, 1], Rotation.concatenate([ra[k], rb[k]]))([fractions[k]]).as_matrix()[0]
        np.testing.assert_allclose(ours[k], expected, atol=1e-9)


def test_large_frames_are_tracked_at_the_working_size(sequence):
    """Frames at twice the size (nearest-neighbour, so that the tracker's area downscaling gives the originals back
    exactly) with `max_pixels` at the originals' pixel count: the same trajectory as the originals', and events in
    the large frames' pixels, image and intrinsics."""
    small, small_events = _track(sequence, range(30), keyframe_threshold=2.0, max_pixels=0)
    fx, fy, cx, cy = sequence.intrinsics.as_array()
    large_intrinsics = np.array([2 * fx, 2 * fy, (cx + 0.5) * 2 - 0.5, (cy + 0.5) * 2 - 0.5])
    tracker = Tracker(TrackerConfig(keyframe_threshold=2.0, max_pixels=160 * 120), large_intrinsics)
    large_events = []
    for i in range(30):
        image = cv2.resize(sequence.image(i), (320, 240), interpolation=cv2.INTER_NEAREST)
        large_events += tracker(float(i), image)
    large, last = tracker.terminate()
    large_events += last
    assert tracker.working_size == (160, 120)
    np.testing.assert_allclose(large.world_from_cam, small.world_from_cam, atol=1e-9)
    small_kf = [e for e in small_events if isinstance(e, KeyframeEvent)]
    large_kf = [e for e in large_events if isinstance(e, KeyframeEvent)]
    assert [e.frame_index for e in large_kf] == [e.frame_index for e in small_kf] and large_kf
    for a, b in zip(small_kf, large_kf):
        np.testing.assert_allclose(b.patch_uv, (a.patch_uv + 0.5) * 2 - 0.5, atol=1e-9)
        np.testing.assert_allclose(b.patch_depth, a.patch_depth, rtol=1e-9)
        assert b.image.shape == (240, 320, 3)
        np.testing.assert_array_equal(b.intrinsics, large_intrinsics)


def test_every_input_gets_the_same_working_size_rule():
    """No dataset has its own: frames over 320x240 pixels are tracked at about that many, aspect kept, whatever
    reader gave them; smaller frames and `max_pixels` 0 at their own size."""
    for (w, h) in ((640, 480), (1241, 376), (1920, 1080)):
        tracker = Tracker(TrackerConfig(), [500.0, 500.0, w / 2, h / 2])
        tracker.image_shape = (h, w)
        tracker._choose_working_size()
        ww, wh = tracker.working_size
        assert abs(ww * wh / (320 * 240) - 1) < 0.01 and abs(ww / wh / (w / h) - 1) < 0.01
    assert Tracker(TrackerConfig(), [500.0, 500.0, 320.0, 240.0]).working_size is None
    for shape, config in (((240, 320), TrackerConfig()), ((480, 640), TrackerConfig(max_pixels=0))):
        tracker = Tracker(config, [500.0, 500.0, 320.0, 240.0])
        tracker.image_shape = shape
        tracker._choose_working_size()
        assert tracker.working_size is None


def test_guided_frames_track_their_older_pairs_from_corrected_starts(sequence, monkeypatch):
    """With `klt_guided_levels` (the default) the older frames' patches are measured guided (at the base image) from
    the newest pair's homography on most frames, as accurately; with None no frame is."""
    guided_calls = []
    from tracker.correspondence import KLTOperator

    correct = KLTOperator.correct
    monkeypatch.setattr(KLTOperator, "correct",
                        lambda self, *a, guided=False, **hints: guided_calls.append(guided)
                        or correct(self, *a, guided=guided, **hints))
    for levels in (0, None):
        guided_calls.clear()
        tracker = Tracker(TrackerConfig(keyframe_threshold=2.0, klt_guided_levels=levels), sequence.intrinsics.as_array())
        for i in range(60):
            tracker(float(i), sequence.image(i))
        trajectory, _ = tracker.terminate()
        assert ate(trajectory.world_from_cam, sequence.gt_poses()[:60]).rmse < ATE_BOUND_60
        guided, fallback = tracker.guided_frames
        if levels is None:
            assert guided == fallback == 0 and not any(guided_calls)
        else:
            assert guided > 0.8 * (60 - 8) and sum(guided_calls) == guided


def test_patches_behind_the_target_camera_are_not_measured():
    """A camera that has driven past a frame's near patches: the operator is told they are not visible, and their
    edges get no weight whatever it returns; the far patches, still in front, keep theirs."""
    from tracker.correspondence import FrameImage

    class Recording:
        def __init__(self):
            self.hints = []

        def correct(self, sources, targets, uv_source, uv_reprojected, guided=False, visible=None):
            self.hints.append(visible)
            return np.zeros_like(uv_reprojected), np.ones_like(uv_reprojected)

    operator = Recording()
    tracker = Tracker(TrackerConfig(), [100.0, 100.0, 80.0, 60.0], operator=operator)
    M = tracker.config.patches_per_frame
    tracker.n = 2
    tracker.frame_index[:2] = [0, 1]
    tracker.images[:2] = [FrameImage(grey=np.zeros((120, 160), np.uint8))] * 2
    tracker.uv[0] = torch.from_numpy(np.random.default_rng(0).uniform([20, 20], [140, 100], (M, 2)))
    near = np.arange(M) % 2 == 0
    tracker.inv_depth[0] = torch.from_numpy(np.where(near, 1.0, 0.2))  # 1 m and 5 m in front of frame 0
    tracker.cam_from_world[1, 2, 3] = -2.0  # frame 1 lies 2 m further along the optical axis
    good, _ = tracker._measure([(0, 1)])
    assert good == M - near.sum()
    np.testing.assert_array_equal(operator.hints[0][0], ~near)
    assert (tracker.edge_weight[:M][near] == 0).all() and (tracker.edge_weight[:M][~near] == 1).all()
    tracker.cam_from_world[1, 2, 3] = -0.5  # every patch in front: no hint
    tracker._measure([(0, 1)])
    assert operator.hints[1] is None


def test_the_guided_homography_is_kept_only_where_it_fits(sequence):
    """`_guess_correction` returns the homography that maps the newest pair's reprojections to its matches, and
    None where the matches have parallax that no homography explains, or too few have weight."""
    tracker = Tracker(TrackerConfig(), sequence.intrinsics.as_array())
    M = tracker.config.patches_per_frame
    rng = np.random.default_rng(0)
    guess = rng.uniform([10, 10], [150, 110], (M, 2))
    H = np.array([[1.0, -0.01, 2.5], [0.012, 1.0, -1.5], [2e-5, -1e-5, 1.0]])
    mapped = cv2.perspectiveTransform(guess[None], H)[0]
    tracker.edge_weight[:M] = 1.0
    tracker.edge_target[:M] = mapped
    from tracker.projective import apply_homography

    fitted = tracker._guess_correction(0, guess)
    np.testing.assert_allclose(apply_homography(fitted, guess), mapped, atol=1e-3)
    tracker.edge_target[:M] = mapped + rng.normal(0, 3.0, (M, 2))  # parallax of a few pixels
    assert tracker._guess_correction(0, guess) is None
    tracker.edge_target[:M] = mapped
    tracker.edge_weight[11:M] = 0.0
    assert tracker._guess_correction(0, guess) is None


def test_the_guiding_pose_is_placed_from_the_newest_pair_and_kept_only_where_it_fits():
    """`_guess_pose` moves the new frame to the pose that its matches with the previous frame give (a translation
    with parallax, which no homography explains) and keeps it where `klt_pose_guided_share` of the matches lie
    within `klt_guided_fit_px` (an option, off by default); with matches off by a few pixels the pose stays where the
    motion model put it."""
    import torch

    from tracker.lie import inverse

    tracker = Tracker(TrackerConfig(), [200.0, 200.0, 160.0, 120.0])
    M = tracker.config.patches_per_frame
    rng = np.random.default_rng(0)
    tracker.n = 2
    tracker.uv[0] = torch.from_numpy(rng.uniform([10, 10], [310, 230], (M, 2)))
    tracker.inv_depth[0] = torch.from_numpy(rng.uniform(0.2, 1.0, M))  # depths 1-5: parallax
    true_pose = np.eye(4)
    true_pose[:3, 3] = [0.05, -0.02, -0.15]  # cam_from_world of the new frame: forward and sideways
    tracker.cam_from_world[1] = torch.eye(4, dtype=torch.float64)  # the motion model's guess: no motion
    fx, fy, cx, cy = 200.0, 200.0, 160.0, 120.0
    uv0, d = tracker.uv[0].numpy(), tracker.inv_depth[0].numpy()
    point = np.stack([(uv0[:, 0] - cx) / fx / d, (uv0[:, 1] - cy) / fy / d, 1 / d], -1)
    in_new = point @ true_pose[:3, :3].T + true_pose[:3, 3]
    matches = np.stack([fx * in_new[:, 0] / in_new[:, 2] + cx, fy * in_new[:, 1] / in_new[:, 2] + cy], -1)
    tracker.frame_index[:2] = [0, 1]
    tracker.edge_src[:M], tracker.edge_dst[:M] = 0, 1  # the newest pair: frame 0's patches seen in frame 1
    tracker.edge_patch[:M] = np.arange(M)
    tracker.edge_weight[:M] = 1.0
    tracker.edge_target[:M] = matches + rng.normal(0, 0.1, (M, 2))
    tracker.config = TrackerConfig(newest_pose_iterations=5, klt_pose_guided_share=0.75)
    assert tracker._guess_pose(0)
    placed = inverse(tracker.cam_from_world[1:2])[0].numpy()
    np.testing.assert_allclose(placed[:3, 3], np.linalg.inv(true_pose)[:3, 3], atol=3e-3)
    tracker.cam_from_world[1] = torch.eye(4, dtype=torch.float64)
    tracker.edge_target[:M] = matches + rng.normal(0, 4.0, (M, 2))
    assert not tracker._guess_pose(0)
    np.testing.assert_array_equal(tracker.cam_from_world[1].numpy(), np.eye(4))


def test_a_fast_camera_is_placed_from_its_correspondences_before_the_outlier_gate(tmp_path):
    """At twice the default room's motion (about 1 degree and 14 mm a frame), the motion model's prediction lies
    several pixels off: gated from there, the new frame's edges all fall out and the trajectory drifts; placed first
    from its correspondences alone (`newest_pose_iterations`), the frame keeps them."""
    from dataparsers.synthetic.variation import Variation
    from dataparsers.synthetic.writer import generate_sequence

    stream = open_stream(generate_sequence(tmp_path / "fast", 80, 320, 240, seed=0, variation=Variation(speed=2.0)))
    gt = stream.gt_poses()
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    placed, _ = _track(stream, range(80))
    predicted, _ = _track(stream, range(80), newest_pose_iterations=0)
    assert ate(placed.world_from_cam, gt).rmse < 0.01 * path
    assert ate(predicted.world_from_cam, gt).rmse > 0.05 * path  # the failure the placement removes


def _initial_frames(caplog) -> list[int]:
    return [int(r.getMessage().split()[-2]) for r in caplog.records if r.getMessage().startswith("tracker initialised on")]


def test_initialisation_starts_once_the_first_patches_have_moved_far_enough(sequence, caplog):
    """`init_flow_px` 32: at 10 times the room's motion (about 12 px a frame here) the tracker starts on the frames
    whose patches have moved 32 px from the first; at the room's own motion, and with the rule off (the default), it
    waits for `init_frames`."""
    caplog.set_level(logging.INFO, logger="tracker.tracker")
    assert TrackerConfig().init_flow_px == 0.0
    _track(sequence, range(0, 20), init_flow_px=32.0)
    fast, _ = _track(sequence, range(0, 200, 10), init_flow_px=32.0)
    _track(sequence, range(0, 200, 10))
    slow_frames, fast_frames, off_frames = _initial_frames(caplog)
    assert slow_frames == off_frames == TrackerConfig().init_frames
    assert 3 <= fast_frames < TrackerConfig().init_frames
    assert len(fast.timestamps) == 20  # (how well such a start tracks is the suite's to judge: benchmarks/track_suite.py)


def test_a_loss_re_initialises_and_the_trajectory_marks_the_new_segment(sequence, tmp_path):
    from tracker.trajectory_io import read_lost_timestamps, read_reinitialised_timestamps, read_tum, write_tum

    config = TrackerConfig(keyframe_threshold=2.0)
    tracker = Tracker(config, sequence.intrinsics.as_array())
    blank = np.full_like(sequence.image(0), 128)  # the lens covered: nothing to track
    frames = [*range(30), *[None] * 14, *range(30, 80)]
    for t, i in enumerate(frames):
        tracker(float(t), blank if i is None else sequence.image(i))
    trajectory, _ = tracker.terminate()
    # Lost from the first blank frame; after max_lost_frames more the tracker starts a new segment and tracks on.
    lost = np.flatnonzero(trajectory.lost)
    assert lost[0] == 30 and len(lost) == config.max_lost_frames + 1 and tracker.initialisations == 2
    start = lost[-1] + 1
    assert trajectory.reinitialised().tolist() == [start]
    assert (trajectory.segment[:start] == 0).all() and (trajectory.segment[start:] == 1).all()
    gt = sequence.gt_poses()
    second = [t for t in range(start, len(frames)) if frames[t] is not None]
    assert len(second) == 50
    assert ate(trajectory.world_from_cam[:30], gt[:30]).rmse < ATE_BOUND_60
    assert ate(trajectory.world_from_cam[second], gt[[frames[t] for t in second]]).rmse < ATE_BOUND_60
    # The TUM file lists the lost frames and where the segment starts; its poses read back unchanged.
    path = tmp_path / "traj.txt"
    write_tum(path, trajectory.timestamps, trajectory.world_from_cam, trajectory.lost, trajectory.segment)
    assert read_reinitialised_timestamps(path).tolist() == [float(start)]
    assert read_lost_timestamps(path).tolist() == [float(t) for t in lost]
    timestamps, poses = read_tum(path)
    assert np.allclose(poses, trajectory.world_from_cam, atol=1e-6) and len(timestamps) == len(frames)


def _trajectory_reference(tracker) -> np.ndarray:
    """(N, 4, 4) world_from_cam of every frame, each resolved on its own through the frames its pose is kept relative
    to (the batched `SlidingWindow.trajectory` is checked against it)."""
    from tracker.trajectory_io import interpolate_world_from_cam

    current = {int(tracker.frame_index[s]): tracker.cam_from_world[s].numpy() for s in range(tracker.n)}

    def resolve(index: int) -> np.ndarray:
        if index in current:
            return current[index]
        if index in tracker.final_cam_from_world:
            return tracker.final_cam_from_world[index]
        if index not in tracker.relative:
            return tracker.anchor
        ref, rel = tracker.relative[index]
        out = rel @ resolve(ref)
        if index in tracker.relative_next:
            nxt, rel_next, fraction = tracker.relative_next[index]
            out = np.linalg.inv(interpolate_world_from_cam(np.linalg.inv(out),
                                                           np.linalg.inv(rel_next @ resolve(nxt)), fraction))
        return out

    return np.stack([np.linalg.inv(resolve(i)) for i in range(len(tracker.timestamps))])


def test_every_snapshot_of_the_trajectory_resolves_each_frame_as_on_its_own(sequence):
    # A static start (frames kept at an accepted frame's pose), the keyframe rule's removals (poses blended between
    # two neighbours) and a small window (keyframes leave it as final, and what depends on them settles).
    tracker = Tracker(TrackerConfig(keyframe_threshold=2.0, removal_window=8), sequence.intrinsics.as_array())
    first = sequence.image(0)
    for i in range(5):
        tracker(float(i), first)
    for i in range(5, 125):
        tracker(float(i), sequence.image(i - 5))
        if i % 10 == 0:
            snapshot = tracker.trajectory()
            assert len(snapshot.world_from_cam) == i + 1
            np.testing.assert_allclose(snapshot.world_from_cam, _trajectory_reference(tracker), rtol=0, atol=1e-12)
    assert tracker.relative_next and tracker.final_cam_from_world and tracker._settled_cam_from_world
    trajectory, _ = tracker.terminate()
    np.testing.assert_allclose(trajectory.world_from_cam, _trajectory_reference(tracker), rtol=0, atol=1e-12)
    assert trajectory.keyframe.sum() == len(tracker.keyframes | {int(f) for f in tracker.frame_index[: tracker.n]})
