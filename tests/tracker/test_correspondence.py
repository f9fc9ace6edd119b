from __future__ import annotations

import cv2
import numpy as np
import pytest

import tracker.correspondence as correspondence
from tracker.correspondence import KLTOperator, blur_reference, wide_blur
from tracker.lucas_kanade import load_lucas_kanade

PATHS = [pytest.param(False, id="opencv"), pytest.param(True, id="kernel")]
"""Lucas-Kanade by OpenCV's calls or by the C++ kernel over prebuilt pyramids (`KLTOperator.native`)."""


def _operator(native: bool, **settings) -> KLTOperator:
    if native and load_lucas_kanade() is None:
        pytest.skip("the C++ Lucas-Kanade kernel did not build")
    return KLTOperator(native=native, **settings)


def _spy_lucas_kanade(monkeypatch, native: bool) -> list[tuple[int, int]]:
    """Records each Lucas-Kanade call, OpenCV's or the kernel's, as (points handed to it, pyramid levels)."""
    calls = []
    if native:
        real = correspondence.track_pairs

        def spy(kernel, sources, targets, shape, points, start, gain, offset, levels, window, **rest):
            calls.append((int(np.isfinite(start).all(-1).sum()), levels))
            return real(kernel, sources, targets, shape, points, start, gain, offset, levels, window, **rest)

        monkeypatch.setattr(correspondence, "track_pairs", spy)
    else:
        real = cv2.calcOpticalFlowPyrLK
        monkeypatch.setattr(cv2, "calcOpticalFlowPyrLK",
                            lambda *a, **k: calls.append((len(a[2]), k["maxLevel"])) or real(*a, **k))
    return calls


def _textured_pair(shift=(3.0, -2.0), seed=0):
    """A smooth random texture (320x240) and the same shifted by `shift` pixels."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 2.0)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX)
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    moved = cv2.warpAffine(base, M, (320, 240), borderMode=cv2.BORDER_REFLECT)
    rgb = lambda a: np.repeat(a.astype(np.uint8)[..., None], 3, 2)
    return rgb(base), rgb(moved)


@pytest.mark.parametrize("native", PATHS)
def test_klt_finds_the_shift_and_skips_starts_far_outside(monkeypatch, native):
    """Points inside get the shift with weight; a start far outside the target image gets no weight and is never
    handed to Lucas-Kanade, and the backward check sees only forward tracks that succeeded."""
    op = _operator(native)
    a, b = _textured_pair()
    src, dst = op.prepare(a), op.prepare(b)
    uv = np.array([[100.0, 100.0], [160.0, 120.0], [220.0, 140.0], [150.0, 60.0]])
    guess = uv.copy()
    guess[3] = [-op.outside_margin - 40.0, 60.0]  # a patch whose reprojection left the view
    calls = _spy_lucas_kanade(monkeypatch, native)
    delta, weight = (a[0] for a in op.correct([src], [dst], uv[None], guess[None]))
    np.testing.assert_allclose((guess + delta)[:3], uv[:3] + [3.0, -2.0], atol=0.1)
    assert (weight[:3] > 0.3).all()
    assert (weight[3] == 0).all() and (delta[3] == 0).all()
    assert [n for n, _ in calls] == [3, 3]  # forward for the three inside, backward for the three that tracked


@pytest.mark.parametrize("native", PATHS)
def test_patches_that_are_not_visible_get_no_weight_and_are_not_tracked(monkeypatch, native):
    """`visible` False (a patch behind the target camera): no weight, no delta, never handed to Lucas-Kanade; the
    visible patches are tracked as without the hint."""
    op = _operator(native)
    a, b = _textured_pair()
    src, dst = op.prepare(a), op.prepare(b)
    uv = np.array([[100.0, 100.0], [160.0, 120.0], [220.0, 140.0], [150.0, 60.0]])
    visible = np.array([True, False, True, True])
    calls = _spy_lucas_kanade(monkeypatch, native)
    delta, weight = (x[0] for x in op.correct([src], [dst], uv[None], uv[None], visible=visible[None]))
    assert [n for n, _ in calls] == [3, 3]
    assert (weight[1] == 0).all() and (delta[1] == 0).all()
    plain_delta, plain_weight = (x[0] for x in op.correct([src], [dst], uv[None], uv[None]))
    np.testing.assert_allclose(delta[visible], plain_delta[visible])
    np.testing.assert_allclose(weight[visible], plain_weight[visible])


@pytest.mark.parametrize("native", PATHS)
def test_pairs_at_once_give_what_pairs_one_by_one_give(native):
    """The batched call over several pairs of frames equals one call per pair."""
    frames = [_textured_pair(shift=(s, -s), seed=int(s)) for s in (1.0, 2.0, 3.0)]
    op = serial = _operator(native)
    sources = [op.prepare(a) for a, _ in frames]
    targets = [op.prepare(b) for _, b in frames]
    rng = np.random.default_rng(0)
    uv = rng.uniform([20, 20], [300, 220], (3, 50, 2))
    guess = uv + rng.normal(0, 0.5, uv.shape)
    delta, weight = op.correct(sources, targets, uv, guess)
    assert delta.shape == weight.shape == (3, 50, 2)
    for p in range(3):
        d, w = serial.correct(sources[p : p + 1], targets[p : p + 1], uv[p : p + 1], guess[p : p + 1])
        np.testing.assert_array_equal(d[0], delta[p])
        np.testing.assert_array_equal(w[0], weight[p])
    shift = np.array([[1.0, -1.0], [2.0, -2.0], [3.0, -3.0]])[:, None]
    good = weight[..., 0] > 0
    assert good.mean() > 0.9
    np.testing.assert_allclose((guess + delta)[good], (uv + shift)[good], atol=0.1)


def test_the_wide_blur_matches_the_full_resolution_blur():
    """The prefilter's blur computed at half resolution stays within a few grey levels of OpenCV's at full
    resolution, on a textured image with a brightness ramp and at the border too; small sigmas are the reference."""
    a, _ = _textured_pair(shift=(0.0, 0.0))
    grey = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey = grey * (0.6 + 0.8 * np.linspace(0, 1, grey.shape[1], dtype=np.float32)[None])
    for sigma in (8.0, 16.0, 24.0):
        fast, reference = wide_blur(grey, sigma), blur_reference(grey, sigma)
        difference = np.abs(fast - reference)
        assert difference.mean() < 0.3 and difference.max() < 4.0, (sigma, difference.mean(), difference.max())
        assert np.abs(reference - grey).mean() > 10 * difference.mean()  # the blur itself is far from the image
    np.testing.assert_array_equal(wide_blur(grey, 4.0), blur_reference(grey, 4.0))


def test_high_pass_prefilter_keeps_matches_exact_under_a_brightness_ramp():
    """A real camera's brightness changes between frames (a gain that varies across the image, an offset) bias
    Lucas-Kanade's matches; with the high-pass prefilter they stay on the shift."""
    a, b = _textured_pair(shift=(3.0, -2.0))
    gain = 0.75 + 0.5 * np.arange(320, dtype=np.float32)[None, :, None] / 320.0
    b = np.clip(b.astype(np.float32) * gain + 10.0, 0, 255).astype(np.uint8)
    uv = np.random.default_rng(1).uniform([30, 30], [290, 210], (1, 80, 2))
    errors = {}
    for sigma in (0.0, 16.0):
        op = KLTOperator(highpass_sigma=sigma)
        delta, weight = op.correct([op.prepare(a)], [op.prepare(b)], uv, uv)
        good = weight[0, :, 0] > 0
        assert good.mean() > 0.9
        errors[sigma] = np.median(np.linalg.norm(delta[0] - [3.0, -2.0], axis=-1)[good])
    assert errors[16.0] < 0.05 < 0.15 < errors[0.0]


@pytest.mark.parametrize("native", PATHS)
def test_the_backward_check_runs_at_the_set_pyramid_levels(monkeypatch, native):
    """The forward track uses the full pyramid, the backward check (which starts at the patch centre) only
    `backward_levels`."""
    calls = _spy_lucas_kanade(monkeypatch, native)
    a, b = _textured_pair()
    uv = np.array([[[100.0, 100.0], [160.0, 120.0]]])
    for backward in (0, 2):
        calls.clear()
        op = _operator(native, levels=3, backward_levels=backward)
        delta, weight = op.correct([op.prepare(a)], [op.prepare(b)], uv, uv)
        assert [levels for _, levels in calls] == [3, backward]
        np.testing.assert_allclose(delta[0], [[3.0, -2.0]] * 2, atol=0.1)
        assert (weight > 0.3).all()


@pytest.mark.parametrize("native", PATHS)
def test_a_guided_call_tracks_forward_at_the_guided_levels(monkeypatch, native):
    """A `guided` call (starts already corrected by the target's own matches) runs the forward track at
    `guided_levels`; an unguided one at the full pyramid."""
    calls = _spy_lucas_kanade(monkeypatch, native)
    a, b = _textured_pair()
    uv = np.array([[[100.0, 100.0], [160.0, 120.0]]])
    start = uv + [[2.6, -1.7]]  # within a pixel of the match (3, -2)
    op = _operator(native, levels=3, backward_levels=0, guided_levels=0)
    for guided, forward_levels in ((True, 0), (False, 3)):
        calls.clear()
        delta, weight = op.correct([op.prepare(a)], [op.prepare(b)], uv, start, guided=guided)
        assert [levels for _, levels in calls] == [forward_levels, 0]
        np.testing.assert_allclose((start + delta)[0], uv[0] + [3.0, -2.0], atol=0.1)
        assert (weight > 0.3).all()


def test_lucas_kanade_sees_the_blurred_frame_and_the_brightness_fit_the_frame_before_it():
    """`smooth_sigma`: the grey image that Lucas-Kanade and patch selection see is blurred by that Gaussian; the
    window statistics of the brightness fit are those of the unblurred frame; 0 leaves the grey frame as it is."""
    from tracker.config import TrackerConfig
    from tracker.tracker import Tracker

    a, _ = _textured_pair(seed=4)
    grey = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    plain, smoothed = KLTOperator(smooth_sigma=0.0).prepare(a), KLTOperator(smooth_sigma=1.0).prepare(a)
    assert np.array_equal(plain.grey, grey)
    assert np.array_equal(smoothed.grey, cv2.GaussianBlur(grey, (0, 0), 1.0))
    assert not np.array_equal(smoothed.grey, grey)
    assert np.array_equal(smoothed.statistics, plain.statistics)
    tracker = Tracker(TrackerConfig(klt_smooth_sigma=0.7), np.array([200.0, 200.0, 160.0, 120.0]))
    assert tracker.operator.smooth_sigma == 0.7 and TrackerConfig().klt_smooth_sigma == 1.0
