"""The error split by time scale: a known drift and a known jitter come out in their own parts."""

from __future__ import annotations

import numpy as np
import pytest

from nerfvo_method.eval.error_split import split_position_error


def _arc(n: int) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses on a 120-degree arc of radius 1.5 (the synthetic rooms' path, roughly)."""
    angle = np.linspace(0, 2 * np.pi / 3, n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3], poses[:, 1, 3], poses[:, 2, 3] = 1.5 * np.cos(angle), 1.5 * np.sin(angle), 0.2 * angle
    return poses


def test_drift_goes_to_the_smooth_part_and_jitter_to_the_rest():
    rng = np.random.default_rng(3)
    gt = _arc(300)
    t = np.linspace(0, 1, 300)
    drift = 0.004 * np.stack([np.sin(2 * np.pi * t), np.cos(3 * np.pi * t), np.sin(np.pi * t) - 0.6], 1)
    jitter = rng.normal(0, 0.001, (300, 3))

    only_drift, only_jitter, both = (gt.copy() for _ in range(3))
    only_drift[:, :3, 3] += drift
    only_jitter[:, :3, 3] += jitter
    both[:, :3, 3] += drift + jitter

    d, j, b = (split_position_error(e, gt, 10.0) for e in (only_drift, only_jitter, both))
    # A drift this slow passes the low-pass almost whole (what the alignment absorbs of it leaves both parts).
    assert d.rest < 0.05 * d.smooth
    # White jitter of 1 mm per axis: sqrt(3) mm in all, of which a Gaussian of 10 frames keeps about 1 / sqrt(35).
    assert j.rest == pytest.approx(np.sqrt(3) * 1e-3, rel=0.1)
    assert j.smooth < 0.25 * j.rest
    # Together each part holds its own.
    assert b.smooth == pytest.approx(d.smooth, rel=0.15)
    assert b.rest == pytest.approx(j.rest, rel=0.15)
    assert b.all == pytest.approx(np.hypot(d.all, j.all), rel=0.05)


def test_the_split_is_blind_to_the_similarity_and_refuses_bad_input():
    gt = _arc(50)
    moved = gt.copy()
    moved[:, :3, 3] = 0.3 * gt[:, :3, 3] @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T + 2.0
    split = split_position_error(moved, gt)
    assert split.all < 1e-9 and split.smooth < 1e-9 and split.rest < 1e-9
    with pytest.raises(ValueError, match="finite"):
        broken = gt.copy()
        broken[4, 0, 3] = np.nan
        split_position_error(broken, gt)
    with pytest.raises(ValueError, match="at least 3"):
        split_position_error(gt[:2], gt[:2])
