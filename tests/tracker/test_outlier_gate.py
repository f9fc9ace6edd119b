"""The bundle adjustment's outlier gate: correspondences that Lucas-Kanade got grossly wrong (a wrong match that
passes the forward-backward check) are left out of each bundle adjustment, on the analytic scene of
`test_initialisation.py` with exact correspondences and a share of coherent 12-pixel errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from analytic_scene import INTRINSICS, H, W, ExactOperator, world_from_cam
from tracker.config import TrackerConfig
from tracker.tracker import Tracker

FRAMES = 40


class OperatorWithOutliers(ExactOperator):
    """Exact correspondences, except one edge in 12 (by patch, source and target frame), matched 12 px off to the
    right (as Lucas-Kanade locked onto the wrong one of two similar spots), with weight 1."""

    def correct(self, sources, targets, uv_source, uv_reprojected, guided=False):
        delta, weight = super().correct(sources, targets, uv_source, uv_reprojected)
        for p, (source, target) in enumerate(zip(sources, targets)):
            wrong = (np.arange(delta.shape[1]) + source.index + 5 * target.index) % 12 == 0
            delta[p, wrong & (weight[p, :, 0] > 0), 0] += 12.0
        return delta, weight


def _track(config: TrackerConfig) -> tuple[Tracker, float]:
    rng = np.random.default_rng(0)
    tracker = Tracker(config, INTRINSICS, operator=OperatorWithOutliers())
    for k in range(FRAMES):
        tracker(float(k), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    trajectory, _ = tracker.terminate()
    # The first pose is the gauge (the identity, as the truth's) and the path is a line, which a Sim(3) alignment
    # cannot take: the error is that of the camera centres under the least-squares scale.
    assert np.allclose(trajectory.world_from_cam[0], np.eye(4))
    centres = trajectory.world_from_cam[:, :3, 3]
    truth = np.stack([world_from_cam(k)[:3, 3] for k in range(FRAMES)])
    scale = (centres * truth).sum() / (centres * centres).sum()
    return tracker, float(np.sqrt(((scale * centres - truth) ** 2).sum(1).mean()))


def test_gross_outliers_are_left_out_and_the_trajectory_stays_exact():
    """With the gate (3 px) the camera centres are within 0.01 mm of the truth over 40 frames (29 cm of travel:
    6e-7 m, as with no outliers at all); without it (`outlier_px=0`, Huber weights only) the same outliers cost
    1.3 mm (checked)."""
    _, error = _track(TrackerConfig())
    assert error < 1e-5


@pytest.mark.parametrize("bound, excluded", [(3.0, True), (0.0, False)])
def test_an_edge_far_from_its_reprojection_is_not_in_the_problem(bound, excluded):
    tracker, _ = _track(replace(TrackerConfig(), outlier_px=bound))
    e = tracker.num_edges
    use = np.flatnonzero(tracker.edge_weight[:e, 0] > 0)
    before = len(tracker._problem(gated=True).edge_patch)
    tracker.edge_target[use[:5]] += 20.0  # five edges now 20 px from where their patches reproject
    after = len(tracker._problem(gated=True).edge_patch)
    assert after == (before - 5 if excluded else before)
