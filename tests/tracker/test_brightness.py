from __future__ import annotations

import cv2
import numpy as np
import pytest

from tracker.brightness import MIN_WINDOWS, _row_median, brightness_change, fit_brightness, sample_nearest
from tracker.correspondence import KLTOperator
from tracker.lucas_kanade import load_lucas_kanade


def test_the_fit_recovers_gain_and_offset_despite_outliers_row_by_row():
    """Each row is its own pair of frames: a gain and an offset with 20 % of the windows wrong, an offset alone,
    and nothing where too few textured windows are seen."""
    rng = np.random.default_rng(0)
    n = 96
    s_mean, s_std = rng.uniform(40, 200, (3, n)), rng.uniform(3, 20, (3, n))
    t_mean = np.stack([1.3 * s_mean[0] - 20 + rng.normal(0, 0.5, n), s_mean[1] + 7.0, s_mean[2] * 0.8])
    t_std = np.stack([1.3 * s_std[0] * rng.uniform(0.97, 1.03, n), s_std[1], s_std[2] * 0.8])
    t_mean[0, :19] = rng.uniform(0, 255, 19)  # occlusions, wrong reprojections
    s_std[2, MIN_WINDOWS - 1 :] = 0.2  # the third pair sees too few textured windows
    source, target = np.stack([s_mean, s_std]), np.stack([t_mean, t_std])
    gain, offset = fit_brightness(source, target)
    assert abs(gain[0] - 1.3) < 0.02 and abs(offset[0] + 20.0) < 2.0, (gain[0], offset[0])
    np.testing.assert_allclose([gain[1], offset[1]], [1.0, 7.0], atol=1e-6)
    assert gain[2] == 1.0 and offset[2] == 0.0
    one_by_one = [fit_brightness(source[:, i : i + 1], target[:, i : i + 1]) for i in range(3)]
    np.testing.assert_allclose(np.array(one_by_one)[:, :, 0].T, np.stack([gain, offset]))


def test_row_median_and_sampling():
    rng = np.random.default_rng(1)
    x, keep = rng.normal(size=(6, 11)), rng.random((6, 11)) > 0.3
    keep[0] = False
    expected = [np.median(row[k]) if k.any() else 0.0 for row, k in zip(x, keep)]
    np.testing.assert_allclose(_row_median(x, keep), expected)
    image = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    uv = np.array([[1.2, 1.6], [3.4, 0.0], [-0.6, 1.0], [np.nan, 1.0]])
    values = sample_nearest([image, image + 100], np.stack([uv, uv[::-1]]))  # (channels, pairs, points)
    np.testing.assert_array_equal(values[:, 0, :2], [[9.0, 3.0], [21.0, 15.0]])
    np.testing.assert_array_equal(values[:, 1, 2:], [[103.0, 109.0], [115.0, 121.0]])
    assert np.isnan(values[:, 0, 2:]).all() and np.isnan(values[:, 1, :2]).all()
    # the mean over [0, 255] of |(gain - 1) x + offset|: 3 throughout; from 0 to 25.5; from -12.75 to +12.75
    np.testing.assert_allclose(brightness_change(np.array([1.0, 1.1, 1.1]), np.array([-3.0, 0.0, -12.75])),
                               [3.0, 12.75, 6.375])


def _low_contrast_pair(shift, gain, offset, seed=0):
    """A smooth texture of about 40 grey levels' range and the same shifted by `shift` px, then gain and offset."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 2.0)
    base = cv2.normalize(base, None, 100, 140, cv2.NORM_MINMAX)
    moved = cv2.warpAffine(base, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), (320, 240),
                           borderMode=cv2.BORDER_REFLECT)
    rgb = lambda a: np.repeat(np.clip(a + 0.5, 0, 255).astype(np.uint8)[..., None], 3, 2)  # noqa: E731
    return rgb(base), rgb(moved * gain + offset)


def _operator(native, **settings):
    if native and load_lucas_kanade() is None:
        pytest.skip("the C++ Lucas-Kanade kernel did not build")
    return KLTOperator(native=native, **settings)


def _track(op, a, b, uv):
    delta, weight = (x[0] for x in op.correct([op.prepare(a)], [op.prepare(b)], uv[None], uv[None]))
    return uv + delta, weight[:, 0]


@pytest.mark.parametrize("native", [False, True], ids=["opencv", "kernel"])
def test_lucas_kanade_at_one_exposure_holds_the_match_and_its_confidence(native):
    """Under a gain of 1.25 and an offset of +5 (35 levels brighter at the texture's mean) the fitted change keeps
    the matches exact and confident; the frames as they are give the photometric confidence of that difference."""
    rng = np.random.default_rng(2)
    uv = np.stack([rng.uniform(40, 280, 60), rng.uniform(40, 200, 60)], 1)
    a, b = _low_contrast_pair((2.0, -1.5), 1.25, 5.0)
    # the fit alone: the default 1 px blur rounds this 40-level texture to whole grey levels once more
    fitted, weight_fitted = _track(_operator(native, smooth_sigma=0.0), a, b, uv)
    plain, weight_plain = _track(_operator(native, brightness=False, smooth_sigma=0.0), a, b, uv)
    tracked = weight_fitted > 0
    assert tracked.mean() > 0.9
    np.testing.assert_allclose(fitted[tracked], uv[tracked] + [2.0, -1.5], atol=0.1)
    assert np.median(weight_fitted[tracked]) > 0.5
    assert np.median(weight_plain) < 0.25


@pytest.mark.parametrize("native", [False, True], ids=["opencv", "kernel"])
def test_frames_at_one_exposure_are_tracked_as_without_the_fit(native):
    """Where the frames' brightness does not change, the fit changes nothing: the same matches and weights."""
    rng = np.random.default_rng(3)
    uv = np.stack([rng.uniform(40, 280, 60), rng.uniform(40, 200, 60)], 1)
    a, b = _low_contrast_pair((3.0, 1.0), 1.0, 0.0)
    fitted, weight_fitted = _track(_operator(native), a, b, uv)
    plain, weight_plain = _track(_operator(native, brightness=False), a, b, uv)
    np.testing.assert_array_equal(weight_fitted, weight_plain)
    np.testing.assert_array_equal(fitted, plain)
