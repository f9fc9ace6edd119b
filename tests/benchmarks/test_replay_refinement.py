"""The replay benchmark's ground-truth start: the exact poses carried into the tracker's world and gauge."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.replay_refinement import ground_truth_in_tracker_world


def _poses(rotvecs: np.ndarray, centres: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), (len(centres), 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(rotvecs).as_matrix()
    out[:, :3, 3] = centres
    return out


def test_ground_truth_in_tracker_world_undoes_the_trackers_similarity_and_keeps_its_gauge():
    rng = np.random.default_rng(0)
    gt = _poses(rng.normal(0, 0.3, (40, 3)), rng.normal(0, 1.0, (40, 3)))
    # A tracker whose world differs from the ground truth's by a similarity (scale 0.4), with a small error on top.
    world_rotation, scale, offset = Rotation.from_rotvec([0.2, -0.5, 0.9]).as_matrix(), 0.4, np.array([1.0, -2.0, 0.5])
    tracked = gt.copy()
    tracked[:, :3, :3] = world_rotation @ gt[:, :3, :3]
    tracked[:, :3, 3] = scale * gt[:, :3, 3] @ world_rotation.T + offset
    tracked[:, :3, 3] += rng.normal(0, 1e-3, (40, 3))
    tracked[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 1e-3, (40, 3))).as_matrix() @ tracked[:, :3, :3]

    exact = ground_truth_in_tracker_world(tracked, gt)

    np.testing.assert_allclose(exact[0], tracked[0], atol=1e-12)  # the gauge: the first frame where the tracker has it
    # The ground truth's relative poses, at the tracker's scale.
    for i in (1, 17, 39):
        rel_exact = np.linalg.inv(exact[0]) @ exact[i]
        rel_gt = np.linalg.inv(gt[0]) @ gt[i]
        np.testing.assert_allclose(rel_exact[:3, :3], rel_gt[:3, :3], atol=1e-9)
        np.testing.assert_allclose(rel_exact[:3, 3], scale * rel_gt[:3, 3], atol=5e-3)
    # Close to the tracked poses (the tracker's small error only), not to the ground truth's own frame.
    assert np.abs(exact[:, :3, 3] - tracked[:, :3, 3]).max() < 1e-2
