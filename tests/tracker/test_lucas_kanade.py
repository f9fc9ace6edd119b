"""The C++ Lucas-Kanade kernel (`tracker.lucas_kanade`) against OpenCV's calcOpticalFlowPyrLK, whose iteration it
reproduces over pyramids built once per frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tracker.brightness import apply_brightness
from tracker.lucas_kanade import DISABLE_ENV, EXTENSION, border, frame_pyramid, load_lucas_kanade, pyramid_levels, track_pairs

CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)


def _frames(seed=0, shift=(2.4, -1.3), size=(240, 320)):
    """A textured grey frame (smooth noise with edges) and the same moved by `shift` pixels, uint8."""
    rng = np.random.default_rng(seed)
    h, w = size
    base = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.5)
    base = cv2.normalize(base, None, 10, 245, cv2.NORM_MINMAX)
    moved = cv2.warpAffine(base, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), (w, h),
                           borderMode=cv2.BORDER_REFLECT)
    return base.astype(np.uint8), moved.astype(np.uint8)


def _opencv(a, b, points, start, levels, window=15):
    end, status, error = cv2.calcOpticalFlowPyrLK(
        a, b, points.astype(np.float32).reshape(-1, 1, 2), start.astype(np.float32).reshape(-1, 1, 2).copy(),
        winSize=(window, window), maxLevel=levels, criteria=CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    return end.reshape(-1, 2), status.reshape(-1).astype(bool), error.reshape(-1)


@pytest.mark.parametrize("levels", [0, 3])
def test_the_kernel_tracks_as_opencv_does(kernel, levels):
    """Points all over the frame, near the border too, from starts up to a few pixels off: the same points succeed
    and their ends and errors agree with OpenCV's to a few hundredths of a pixel and of a grey level (float against
    OpenCV's fixed point)."""
    a, b = _frames()
    rng = np.random.default_rng(1)
    points = rng.uniform([2, 2], [317, 237], (600, 2))
    start = points + rng.normal(0, 1.5 if levels == 0 else 4.0, points.shape)
    end_cv, ok_cv, error_cv = _opencv(a, b, points, start, levels)
    end, ok, error = track_pairs(kernel, [frame_pyramid(a, levels, 15)], [frame_pyramid(b, levels, 15)], a.shape,
                                 points[None], start[None], np.ones(1), np.zeros(1), levels, 15)
    end, ok, error = end[0], ok[0], error[0]
    assert ok_cv.mean() > 0.8 and (ok == ok_cv).mean() > 0.99
    both = ok & ok_cv
    distance = np.linalg.norm(end - end_cv, axis=1)[both]
    assert np.median(distance) < 0.01 and np.percentile(distance, 95) < 0.05, np.percentile(distance, [50, 95])
    assert np.percentile(np.abs(error - error_cv)[both], 95) < 0.05
    assert np.isinf(error[~ok]).all()


@pytest.mark.parametrize("of_target", [False, True], ids=["template", "searched"])
def test_a_gain_and_offset_in_the_kernel_is_the_brightness_changed_8_bit_frame(kernel, of_target):
    """gain * grey + offset applied inside the kernel, to the template frame or to the searched one, tracks as
    OpenCV does on that frame changed by it as an 8-bit image (`apply_brightness`), its highlights saturated; the
    other frame is at the changed exposure (as the operator's pairs are)."""
    a, b = _frames(seed=3)
    gain, offset = 2.0, -150.0
    if not of_target:  # a's windows at b's exposure
        b = apply_brightness(b, gain, offset)
        reference = (apply_brightness(a, gain, offset), b)
    else:  # b's windows against a at b's exposure
        a = apply_brightness(a, gain, offset)
        reference = (a, apply_brightness(b, gain, offset))
    assert ((reference[1 - of_target] == 255) | (reference[1 - of_target] == 0)).mean() > 0.03  # saturated
    rng = np.random.default_rng(4)
    points = rng.uniform([20, 20], [300, 220], (300, 2))
    start = points + rng.normal(0, 1.0, points.shape)
    end_cv, ok_cv, error_cv = _opencv(*reference, points, start, 3)
    end, ok, error = track_pairs(kernel, [frame_pyramid(a, 3, 15)], [frame_pyramid(b, 3, 15)], a.shape, points[None],
                                 start[None], np.array([gain]), np.array([offset]), 3, 15, of_target=of_target)
    both = ok[0] & ok_cv
    assert both.mean() > 0.8 and (ok[0] == ok_cv).mean() > 0.95
    # (OpenCV's changed frame is rounded to whole grey levels, its gradient taken after the saturation)
    distance = np.linalg.norm(end[0] - end_cv, axis=1)[both]
    assert np.median(distance) < 0.03 and np.percentile(distance, 90) < 0.15, np.percentile(distance, [50, 90])
    assert np.median(np.abs(error[0] - error_cv)[both]) < 0.5


def test_pyramids_hold_the_levels_opencv_builds_and_their_borders(kernel):
    """A small frame gets the levels OpenCV would build (none not larger than the window); each level's grey
    levels carry OpenCV's reflected border, its gradients a zero one; starts that are NaN are not tracked."""
    for size, wanted in (((240, 320), 3), ((152, 504), 3), ((60, 80), 3), ((20, 30), 2)):
        a = np.zeros(size, np.uint8)
        have, _ = cv2.buildOpticalFlowPyramid(a, (15, 15), wanted, withDerivatives=False)
        assert pyramid_levels(*size, 15, wanted) == have, size
    a, b = _frames(size=(60, 80))
    levels, pad = pyramid_levels(60, 80, 15, 3), border(15)
    pyramid = frame_pyramid(a, levels, 15)
    image = pyramid[0, : (60 + 2 * pad) * (80 + 2 * pad)].reshape(60 + 2 * pad, 80 + 2 * pad)
    np.testing.assert_array_equal(image, cv2.copyMakeBorder(a, pad, pad, pad, pad, cv2.BORDER_REFLECT_101))
    dx = pyramid[1, : image.size].reshape(image.shape)
    assert (dx[:pad] == 0).all() and (dx[:, -pad:] == 0).all()
    np.testing.assert_allclose(dx[pad:-pad, pad:-pad], cv2.Scharr(a, cv2.CV_32F, 1, 0) / 32.0, atol=1e-4)
    points = np.array([[[40.0, 30.0], [20.0, 20.0]]])
    start = np.array([[[np.nan, 30.0], [20.0, 20.0]]])
    end, ok, error = track_pairs(kernel, [pyramid], [frame_pyramid(b, levels, 15)], a.shape, points, start,
                                 np.ones(1), np.zeros(1), levels, 15)
    assert not ok[0, 0] and np.isnan(end[0, 0]).all() and ok[0, 1]
    with pytest.raises(RuntimeError, match="fewer pyramid levels"):
        track_pairs(kernel, [pyramid], [pyramid], a.shape, points, start, np.ones(1), np.zeros(1), levels + 1, 15)


def test_the_kernel_can_be_switched_off(monkeypatch):
    """NERFVO_LUCAS_KANADE=torch: no kernel, and the operator calls OpenCV."""
    from tracker.correspondence import KLTOperator

    monkeypatch.setenv(DISABLE_ENV, "torch")
    monkeypatch.setattr(EXTENSION, "_state", {})
    assert load_lucas_kanade() is None
    a, _ = _frames()
    frame = KLTOperator().prepare(np.repeat(a[..., None], 3, 2))
    assert frame.pyramid is None
