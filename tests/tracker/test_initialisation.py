"""The tracker's initialisation with exact correspondences: an analytic scene (a ball in front of a wall) and an
operator that returns each patch's true reprojection, so that any error left is the initialisation's."""

from __future__ import annotations

import numpy as np
import pytest
from analytic_scene import INTRINSICS, H, W, ExactOperator, correction, true_z, world_from_cam

from tracker.config import TrackerConfig
from tracker.tracker import Tracker
from tracker.trajectory_error import rotation_angles_deg


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_initialised_depths_and_poses_match_the_truth_up_to_scale(seed):
    """After the 8 initial frames, the first frame's inverse depths are proportional to the true ones and the last
    initial pose's translation points the true way: the initial bundle adjustment found the exact solution, not a
    local minimum (DPVO's flat start alone settled in one on a benchmark room, with a quarter of the depths off by
    over 3x)."""
    rng = np.random.default_rng(seed)
    tracker = Tracker(TrackerConfig(seed=seed), INTRINSICS, operator=ExactOperator())
    for k in range(8):
        tracker(float(k), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    assert tracker.initialized
    uv = tracker.uv[0].numpy()
    ratio = tracker.inv_depth[0].numpy() * true_z(uv, 0)  # constant where the depths are right up to scale
    assert np.quantile(np.abs(ratio / np.median(ratio) - 1), 0.9) < 0.02
    last_from_first = tracker.cam_from_world[7].numpy() @ np.linalg.inv(tracker.cam_from_world[0].numpy())
    truth = np.linalg.inv(world_from_cam(7)) @ world_from_cam(0)
    t, t_true = last_from_first[:3, 3], truth[:3, 3]
    cos = np.clip(t @ t_true / np.linalg.norm(t) / np.linalg.norm(t_true), -1.0, 1.0)
    assert np.degrees(np.arccos(cos)) < 2.0


class GroundTruthOperator(ExactOperator):
    """Each patch centre's reprojection from a generated room's ground-truth depth (at the nearest pixel) and poses."""

    def __init__(self, stream):
        super().__init__()
        self.intrinsics = stream.intrinsics.as_array()
        self.poses = stream.gt_poses()
        self.depths = [stream.gt_depth(i) for i in range(len(stream))]

    def correct(self, sources, targets, uv_source, uv_reprojected, guided=False):
        delta, weight = np.zeros_like(uv_source), np.zeros_like(uv_source)
        fx, fy, cx, cy = self.intrinsics[:4]
        for p, (a, b) in enumerate(zip(sources, targets)):
            uv = uv_source[p]
            depth = self.depths[a.index]
            h, w = depth.shape
            px = np.clip(np.round(uv).astype(int), 0, [w - 1, h - 1])
            z = depth[px[:, 1], px[:, 0]]
            X = np.stack([(uv[:, 0] - cx) / fx * z, (uv[:, 1] - cy) / fy * z, z, np.ones_like(z)], 1)
            Y = (np.linalg.inv(self.poses[b.index]) @ self.poses[a.index] @ X.T).T
            delta[p], weight[p] = correction(Y, self.intrinsics, uv, uv_reprojected[p], w, h, valid=z > 0)
        return delta, weight


def test_initialisation_on_the_room_where_the_flat_start_fails(tmp_path):
    """The first frames of the seed-2 benchmark room (generated, 320x240), exact correspondences: from DPVO's flat
    start alone bundle adjustment settles in a local minimum there (checked: with `init_two_view_gain=1`, which never
    keeps the two-view start, this test fails, 90 % of the first frame's depths within 84 % instead of 2 %); the
    two-view start finds the exact solution (within 1e-9). On the analytic scene above both starts do."""
    from dataparsers.detect import open_stream
    from dataparsers.synthetic.writer import generate_sequence

    stream = open_stream(generate_sequence(tmp_path / "seed2", 8, 320, 240, seed=2))
    tracker = Tracker(TrackerConfig(), stream.intrinsics.as_array(), operator=GroundTruthOperator(stream))
    for k in range(len(stream)):
        tracker(float(k), stream.image(k))
    assert tracker.initialized
    uv = tracker.uv[0].numpy()
    depth = stream.gt_depth(0)
    z = depth[np.round(uv[:, 1]).astype(int).clip(0, 239), np.round(uv[:, 0]).astype(int).clip(0, 319)]
    ratio = tracker.inv_depth[0].numpy() * z
    assert np.quantile(np.abs(ratio / np.median(ratio) - 1), 0.9) < 0.02


def test_initialisation_under_a_fast_turn(tmp_path):
    """A generated room turned about 3 degrees a frame from its first frame (hand-held at 4.5 times the default
    motion, seed 24, which neither half of the tracker's suite holds), Lucas-Kanade: each initial frame starts turned
    by its newest pair's rotation, so the first frame's patches are still found in the later initial frames, and
    every pose of the first 12 frames is within 1 degree of the truth's rotation since the first frame (checked: with
    DPVO's flat start, `init_rotation_start=False`, 4.3 degrees)."""
    from dataparsers.detect import open_stream
    from dataparsers.synthetic.variation import Variation
    from dataparsers.synthetic.writer import generate_sequence

    variation = Variation(motion="handheld", speed=4.5, exposure=0.2)
    stream = open_stream(generate_sequence(tmp_path / "fast", 12, 320, 240, seed=24, variation=variation))
    tracker = Tracker(TrackerConfig(), stream.intrinsics.as_array())
    for k in range(len(stream)):
        tracker(float(k), stream.image(k))
    assert tracker.initialized
    estimate, truth = tracker.trajectory().world_from_cam[:, :3, :3], stream.gt_poses()[:, :3, :3]
    since_first = "ji,njk->nik"  # each rotation relative to the first frame's
    error = rotation_angles_deg(np.einsum(since_first, estimate[0], estimate[1:]),
                                np.einsum(since_first, truth[0], truth[1:]))
    assert (error < 1.0).all(), error
