from __future__ import annotations

import numpy as np
import pytest

from tracker.trajectory_error import rotation_angles_deg
from tracker.two_view import relative_rotation, two_view_start

INTRINSICS = np.array([250.0, 250.0, 160.0, 120.0])


def _project(points_cam: np.ndarray) -> np.ndarray:
    fx, fy, cx, cy = INTRINSICS
    return np.stack([fx * points_cam[:, 0] / points_cam[:, 2] + cx, fy * points_cam[:, 1] / points_cam[:, 2] + cy], 1)


def _scene(n=80, seed=0):
    rng = np.random.default_rng(seed)
    uv = rng.uniform([10, 10], [310, 230], (n, 2))
    depth = rng.uniform(1.0, 3.0, n)
    fx, fy, cx, cy = INTRINSICS
    return np.stack([(uv[:, 0] - cx) / fx * depth, (uv[:, 1] - cy) / fy * depth, depth], 1)


def _rotation(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


@pytest.mark.parametrize("noise_px", [0.0, 0.2])
def test_recovers_the_motion_direction_and_the_depths_up_to_scale(noise_px):
    """A 6 cm sideways-and-forward move with a 3 degree turn in front of points 1-3 m away (the initial frames'
    geometry): translation direction within 3 degrees, inverse depths proportional to the true ones."""
    X = _scene()
    R = _rotation([0.2, 1.0, 0.1], 3.0)
    t = np.array([0.05, 0.01, 0.03])
    rng = np.random.default_rng(1)
    a = _project(X) + rng.normal(0, noise_px, (len(X), 2))
    b = _project(X @ R.T + t) + rng.normal(0, noise_px, (len(X), 2))
    start = two_view_start(a, b, INTRINSICS)
    assert start is not None
    direction = start.last_from_first[:3, 3] / np.linalg.norm(start.last_from_first[:3, 3])
    assert np.degrees(np.arccos(direction @ (t / np.linalg.norm(t)))) < 3.0
    np.testing.assert_allclose(start.last_from_first[:3, :3], R, atol=0.01)
    ok = np.isfinite(start.inv_depth)
    assert ok.mean() > 0.8
    ratio = start.inv_depth[ok] * X[ok, 2]  # constant where the depths are right up to scale
    assert np.median(np.abs(ratio / np.median(ratio) - 1)) < (0.01 if noise_px == 0 else 0.1)
    assert np.median(1.0 / start.inv_depth[ok]) == pytest.approx(1.0, rel=0.05)  # the scale: median depth 1


def test_pure_rotation_and_too_few_points_are_degenerate():
    X = _scene()
    a = _project(X)
    b = _project(X @ _rotation([0, 1, 0], 4.0).T)
    assert two_view_start(a, b, INTRINSICS) is None
    assert two_view_start(a[:10], a[:10] + 5.0, INTRINSICS) is None


def _angle_deg(a, b):
    return float(rotation_angles_deg(a[None], b[None])[0])


def test_the_relative_rotation_of_a_turn_ignores_a_small_translation_and_wrong_matches():
    """A 4 degree turn in front of points 1-3 m away: exact for a pure turn; with 1 cm of translation (a parallax
    of 0.3 degrees at 2 m, which a rotation partly takes up) within 0.5 degrees, and a tenth of the matches wrong
    by 20 px change it by under 0.02 degrees; None with too few weighted matches."""
    X = _scene(n=120)
    R = _rotation([0.3, 1.0, -0.2], 4.0)
    a = _project(X)
    b = _project(X @ R.T)
    np.testing.assert_allclose(relative_rotation(a, b, np.ones(len(a)), INTRINSICS), R, atol=1e-9)
    b = _project(X @ R.T + np.array([0.01, 0.0, 0.005]))
    clean = relative_rotation(a, b, np.ones(len(a)), INTRINSICS)
    b[::10] += 20.0
    estimate = relative_rotation(a, b, np.ones(len(a)), INTRINSICS)
    assert _angle_deg(estimate, R) < 0.5
    assert _angle_deg(estimate, clean) < 0.02
    weight = np.zeros(len(a))
    weight[:11] = 1.0
    assert relative_rotation(a, b, weight, INTRINSICS) is None
