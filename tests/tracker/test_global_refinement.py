"""The bundle adjustment of the whole sequence (`global_iterations`): its sparse step against the window's dense one,
what the archive keeps, and what it buys over the sliding window on the analytic scene with noisy correspondences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from analytic_scene import INTRINSICS, H, W, ExactOperator, world_from_cam
from test_bundle_adjustment import _skip_without_kernels, hard_problem
from tracker.bundle_adjustment import gauss_newton_step
from tracker.config import TrackerConfig
from tracker.global_refinement import build_problem, follow_refined
from tracker.lie import se3_exp
from tracker.measurement_archive import ArchivedEdges
from tracker.tracker import Tracker
from tracker.trajectory import Trajectory

FRAMES = 60


@pytest.mark.parametrize("solve", ["dense", "banded", "sparse LU"])
@pytest.mark.parametrize("terms", ["cpp", "torch", "torch in chunks of 97 edges"])
@pytest.mark.parametrize("free", ["both", "poses only", "depths only"])
def test_the_sparse_step_equals_the_dense_one(monkeypatch, terms, free, solve):
    """The same step as `gauss_newton_step` on `hard_problem` (invalid edges, a robust weight, fixed poses and
    depths), also with the poses or the depths fixed; the per-edge terms in C++, in torch in one piece or in chunks;
    the reduced system solved dense, as a band or by sparse LU."""
    import tracker.global_bundle_adjustment as gba

    _skip_without_kernels(terms == "cpp")
    if terms == "cpp":
        from tracker.native_kernels import load_kernels

        assert hasattr(load_kernels(), "edge_system") and hasattr(load_kernels(), "schur_blocks")
    if "chunks" in terms:
        monkeypatch.setattr(gba, "EDGE_CHUNK", 97)
    if solve != "dense":
        monkeypatch.setattr(gba, "DENSE_SOLVE", 0)
        monkeypatch.setattr(gba, "BAND_FRACTION", 1.0 if solve == "banded" else 0.0)
    problem, noisy, depth = hard_problem()
    if free == "poses only":
        problem = replace(problem, depth_free=torch.zeros_like(problem.depth_free))
    if free == "depths only":
        problem = replace(problem, pose_free=torch.zeros_like(problem.pose_free))
    for kwargs in ({}, {"lm": 1e-3, "ep": 1e-6, "huber": 1.0}):
        dense = gauss_newton_step(problem, noisy, depth, **kwargs)
        sparse = gba.sparse_gauss_newton_step(problem, noisy, depth, use_kernels=terms == "cpp", **kwargs)
        assert (dense[0] - sparse[0]).abs().max() < 1e-10
        assert (dense[1] - sparse[1]).abs().max() < 1e-10
        assert torch.isclose(dense[2], sparse[2], rtol=1e-9)
        moved = (sparse[0] - noisy).abs().max() if free != "depths only" else (sparse[1] - depth).abs().max()
        assert moved > 1e-4


class NoisyOperator(ExactOperator):
    """Exact correspondences plus Gaussian noise of 0.5 px, drawn per (source, target) pair of frames."""

    def correct(self, sources, targets, uv_source, uv_reprojected, guided=False):
        delta, weight = super().correct(sources, targets, uv_source, uv_reprojected)
        for p, (source, target) in enumerate(zip(sources, targets)):
            rng = np.random.default_rng(1000 * source.index + target.index)
            delta[p] += 0.5 * rng.standard_normal(delta[p].shape)
        return delta, weight


class CountingTracker(Tracker):
    """Counts the weighted correspondences it stores as edges."""

    weighted = 0

    def _measure(self, pairs, correction=None, guided=False):
        good, guess = super()._measure(pairs, correction, guided)
        self.weighted += good
        return good, guess


def _centre_error(trajectory: Trajectory) -> float:
    """RMS of the camera centres after the least-squares scale (the first pose is the truth's, the path a line)."""
    centres = trajectory.world_from_cam[:, :3, 3]
    truth = np.stack([world_from_cam(k)[:3, 3] for k in range(len(centres))])
    scale = (centres * truth).sum() / (centres * centres).sum()
    return float(np.sqrt(((scale * centres - truth) ** 2).sum(1).mean()))


def _track(global_iterations: int, **config) -> tuple[CountingTracker, Trajectory]:
    rng = np.random.default_rng(0)
    tracker = CountingTracker(TrackerConfig(global_iterations=global_iterations, **config), INTRINSICS,
                              operator=NoisyOperator())
    for k in range(FRAMES):
        tracker(float(k), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    trajectory, _ = tracker.terminate()
    return tracker, trajectory


def test_the_whole_sequence_is_closer_to_the_truth_than_the_window_left_it():
    window_tracker, window = _track(0)
    tracker, refined = _track(10)
    assert window_tracker.archive is None  # off: nothing kept beyond the window
    assert not refined.lost.any() and np.allclose(refined.world_from_cam[0], np.eye(4))
    # Every weighted correspondence that was measured is in the archive, once.
    assert len(tracker.archive.edges()) == tracker.weighted
    assert set(tracker.archive.patches) == set(range(FRAMES))
    before, after = _centre_error(window), _centre_error(refined)
    assert after < 0.8 * before, (before, after)  # measured: 0.89 and 0.52 mm


def test_the_archive_keeps_the_last_global_frames():
    full, _ = _track(10)
    tracker, refined = _track(10, global_frames=20)
    window = set(tracker.frame_index[: tracker.n].tolist())  # always in the problem
    kept = set(tracker.archive.patches)
    # The bound, to within the window (a frame archived after a later one waits for it).
    assert all(f >= FRAMES - 20 - TrackerConfig().removal_window for f in kept - window)
    assert len(kept) < FRAMES / 2 and len(tracker.archive.edges()) < 0.6 * len(full.archive.edges())
    assert not refined.lost.any() and np.isfinite(refined.world_from_cam).all()


def test_frames_left_out_follow_the_nearest_refined_frame():
    rng = np.random.default_rng(0)
    poses = se3_exp(torch.from_numpy(0.1 * rng.standard_normal((6, 6)))).numpy()
    refined_frames = np.array([1, 2, 4])
    refined = se3_exp(torch.from_numpy(0.1 * rng.standard_normal((3, 6)))).numpy() @ poses[refined_frames]
    out = follow_refined(poses, refined, refined_frames)
    assert np.allclose(out[refined_frames], refined)
    for frame, reference in ((0, 1), (3, 2), (5, 4)):  # before the first: the first; else the nearest before
        assert np.allclose(np.linalg.inv(out[reference]) @ out[frame], np.linalg.inv(poses[reference]) @ poses[frame])
        assert not np.allclose(out[frame], poses[frame])


def test_each_segment_has_its_own_gauge_and_lost_frames_are_left_out():
    M = 4
    frames = 8
    lost = np.zeros(frames, bool)
    lost[3] = True
    segment = (np.arange(frames) >= 5).astype(int)
    trajectory = Trajectory(np.arange(frames, dtype=float), np.repeat(np.eye(4)[None], frames, 0),
                            np.ones(frames, bool), lost, segment)
    patches = {f: (np.full((M, 2), 10.0 + f), np.ones(M)) for f in range(frames)}
    # Segment one: frames 0-3, segment two (after a re-initialisation): frames 5-7; frame 4 has patches, no edge.
    pairs = [(0, 1), (1, 2), (2, 3), (3, 2), (5, 6), (6, 7), (7, 5)]
    src, dst = np.repeat([p[0] for p in pairs], M), np.repeat([p[1] for p in pairs], M)
    edges = ArchivedEdges(src, np.tile(np.arange(M), len(pairs)), dst, np.zeros((len(src), 2)),
                          np.ones((len(src), 2)))
    glob = build_problem(trajectory, edges, patches, INTRINSICS, M)
    assert list(glob.frames) == [0, 1, 2, 5, 6, 7]  # 3 is lost, 4 has no edge
    assert glob.problem.pose_free.tolist() == [False, True, True, False, True, True]
    assert len(glob.problem.edge_patch) == 5 * M  # the edges into and out of frame 3 are left out
    assert glob.problem.uv.shape == (6 * M, 2) and glob.inv_depth.shape == (6 * M,)
