"""Warped Lucas-Kanade windows: the reprojection's pixel Jacobian (`projective.transfer_pairs_with_jacobian`), the warps made
from it (`correspondence.template_warps`), and the kernel tracking with them (`lucas_kanade.track_pairs(warp=...)`)
where a patch's neighbourhood changes scale or turns between frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from tracker.correspondence import MAX_WARP, MIN_WARP_PX, KLTOperator, template_warps
from tracker.lie import se3_exp
from tracker.lucas_kanade import frame_pyramid, track_pairs
from tracker.projective import reproject_pairs, transfer_pairs, transfer_pairs_with_jacobian


def _texture(seed=0, size=(240, 320)):
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(0, 255, size).astype(np.float32), (0, 0), 2.0)
    return cv2.normalize(base, None, 10, 245, cv2.NORM_MINMAX).astype(np.uint8)


def _warped_pair(scale: float, degrees: float, seed=0):
    """A frame and the same turned by `degrees` and scaled by `scale` about its centre, with the 2x3 map from the
    first frame's pixels to the second's."""
    a = _texture(seed)
    h, w = a.shape
    affine = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), degrees, scale)
    b = cv2.warpAffine(a, affine, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return a, b, affine


def test_the_pixel_jacobian_is_the_reprojections_derivative():
    """d(uv_j) / d(uv_i) at a fixed inverse depth equals central differences of `reproject_pairs`; the
    reprojections beside it are `transfer_pairs`'."""
    rng = np.random.default_rng(0)
    j_from_i = np.stack([se3_exp(torch.from_numpy(rng.normal(0, 0.2, (1, 6))))[0].numpy() for _ in range(3)])
    uv = rng.uniform([0, 0], [320, 240], (3, 20, 2))
    inv_depth = rng.uniform(0.2, 1.0, (3, 20))
    intrinsics = np.array([200.0, 210.0, 160.0, 120.0])
    uv_j, in_front, jacobian = transfer_pairs_with_jacobian(j_from_i, uv, inv_depth, intrinsics)
    for x, y in zip((uv_j, in_front), transfer_pairs(j_from_i, uv, inv_depth, intrinsics)):
        np.testing.assert_array_equal(x, y)
    e = 1e-5
    columns = [(reproject_pairs(j_from_i, uv + step, inv_depth, intrinsics)
                - reproject_pairs(j_from_i, uv - step, inv_depth, intrinsics)) / (2 * e)
               for step in (np.array([e, 0.0]), np.array([0.0, e]))]
    np.testing.assert_allclose(jacobian, np.stack(columns, -1), atol=1e-6)
    # moving straight ahead by a tenth of the depth, a patch grows by 1 / 0.9 in both directions
    forward = np.eye(4)[None].copy()
    forward[0, 2, 3] = -0.1
    grown = transfer_pairs_with_jacobian(forward, np.array([[[160.0, 120.0]]]), np.ones((1, 1)), intrinsics)[2]
    np.testing.assert_allclose(grown[0, 0], np.eye(2) / 0.9)


def test_warps_are_the_jacobians_inverse_forward_and_itself_backward_within_their_bounds():
    """The forward track's template warp inverts the Jacobian, the backward check's is the Jacobian; the identity
    (exactly) where it is not finite, changes scale beyond MAX_WARP, or moves no corner of the window by
    MIN_WARP_PX."""
    half = 7.0  # a 15-pixel window
    cases = {
        "scaled": np.eye(2) * 1.2,
        "turned": cv2.getRotationMatrix2D((0, 0), 10.0, 1.0)[:, :2],
        "too little": np.eye(2) * (1 + 0.5 * MIN_WARP_PX / half),
        "too much": np.eye(2) * (MAX_WARP * 1.1),
        "shrunk too much": np.eye(2) / (MAX_WARP * 1.1),
        "not finite": np.full((2, 2), np.nan),
    }
    jacobian = np.stack(list(cases.values()))[None]  # (1, 6, 2, 2)
    forward, backward = template_warps(jacobian, 15)
    for k, name in enumerate(cases):
        if name in ("scaled", "turned"):
            np.testing.assert_allclose(backward[0, k], cases[name])
            np.testing.assert_allclose(forward[0, k] @ cases[name], np.eye(2), atol=1e-12)
        else:
            assert (forward[0, k] == np.eye(2)).all() and (backward[0, k] == np.eye(2)).all(), name


@pytest.mark.parametrize("scale, degrees", [(1.2, 0.0), (0.85, 0.0), (1.0, 12.0), (1.15, -8.0)])
def test_a_warped_window_follows_a_change_of_scale_and_a_turn(kernel, scale, degrees):
    """Frames related by a known scale and turn: translated windows end off the true match and with a large
    window difference; windows warped by the true map's inverse end on it (hundredths of a pixel) and succeed where
    the translated ones do."""
    a, b, affine = _warped_pair(scale, degrees)
    rng = np.random.default_rng(1)
    points = rng.uniform([60, 60], [260, 180], (300, 2))
    truth = points @ affine[:, :2].T + affine[:, 2]
    start = truth + rng.normal(0, 1.5, points.shape)
    pa, pb = frame_pyramid(a, 3, 15), frame_pyramid(b, 3, 15)
    warp = np.broadcast_to(np.linalg.inv(affine[:, :2]), (1, 300, 2, 2))
    results = {}
    for name, w in (("translated", None), ("warped", warp)):
        end, ok, error = track_pairs(kernel, [pa], [pb], a.shape, points[None], start[None], np.ones(1), np.zeros(1),
                                     3, 15, warp=w)
        results[name] = (np.linalg.norm(end[0] - truth, axis=1), ok[0], error[0])
    distance, ok, error = results["warped"]
    plain_distance, plain_ok, plain_error = results["translated"]
    assert ok.mean() >= plain_ok.mean() and ok.mean() > 0.95
    assert np.median(distance[ok]) < 0.03, np.median(distance[ok])
    assert np.median(distance[ok]) < 0.5 * np.median(plain_distance[plain_ok])
    assert np.median(error[ok]) < 0.6 * np.median(plain_error[plain_ok])


def test_an_identity_warp_is_the_translated_window_and_a_warp_beyond_the_border_is_not_tracked(kernel):
    """The identity as a warp gives the translated window's result bit for bit; a window warped beyond the level's
    border is not tracked at the base level (no point is tracked from outside what was sampled)."""
    a, b, _ = _warped_pair(1.0, 0.0)
    rng = np.random.default_rng(2)
    points = rng.uniform([5, 5], [315, 235], (200, 2))
    start = points + rng.normal(0, 1.0, points.shape)
    pa, pb = frame_pyramid(a, 3, 15), frame_pyramid(b, 3, 15)
    plain = track_pairs(kernel, [pa], [pb], a.shape, points[None], start[None], np.ones(1), np.zeros(1), 3, 15)
    same = track_pairs(kernel, [pa], [pb], a.shape, points[None], start[None], np.ones(1), np.zeros(1), 3, 15,
                       warp=np.broadcast_to(np.eye(2), (1, 200, 2, 2)))
    for x, y in zip(plain, same):
        np.testing.assert_array_equal(x, y)
    corner = np.array([[[1.0, 1.0]]])
    end, ok, _ = track_pairs(kernel, [pa], [pb], a.shape, corner, corner, np.ones(1), np.zeros(1), 0, 15,
                             warp=np.eye(2)[None, None] * 4.0)
    assert not ok[0, 0]
    with pytest.raises(RuntimeError, match="warp"):
        track_pairs(kernel, [pa], [pb], a.shape, corner, corner, np.ones(1), np.zeros(1), 0, 15,
                    warp=np.repeat(np.eye(2)[None, None], 2, 1))  # two warps for one point


def test_the_operator_warps_its_windows_from_the_jacobian_it_is_given(kernel):
    """`KLTOperator.correct(..., warp=J)`: on frames 25 % apart in scale, more correspondences pass the
    forward-backward check and land on the true match than with translated windows (`warp=False`), which the
    operator also falls back to without a Jacobian."""
    a, b, affine = _warped_pair(1.25, 0.0, seed=5)
    rgb = lambda g: np.repeat(g[..., None], 3, 2)  # noqa: E731
    rng = np.random.default_rng(3)
    points = rng.uniform([70, 60], [250, 180], (1, 96, 2))
    truth = points @ affine[:, :2].T + affine[:, 2]
    start = truth + rng.normal(0, 1.0, truth.shape)
    jacobian = np.broadcast_to(affine[:, :2], (1, 96, 2, 2))
    passed = {}
    for name, operator, hint in (("warped", KLTOperator(), jacobian), ("translated", KLTOperator(warp=False), jacobian),
                                 ("no jacobian", KLTOperator(), None)):
        fa, fb = operator.prepare(rgb(a)), operator.prepare(rgb(b))
        delta, weight = operator.correct([fa], [fb], points, start, warp=hint)
        on_match = np.linalg.norm(start + delta - truth, axis=-1) < 0.5
        passed[name] = int(((weight[..., 0] > 0) & on_match).sum())
    assert passed["translated"] == passed["no jacobian"]
    assert passed["warped"] > 80 and passed["warped"] >= passed["translated"] + 20, passed


def test_a_warped_window_at_the_frame_border_is_not_pulled_by_the_reflected_border(kernel):
    """Template windows that reach past the template frame's edge (patches 3-10 px from it, in a frame shrunk by
    0.85 about its centre, so that their matches lie well inside): the reflected grey levels beyond the edge carry
    no gradient, as in the pyramid's translated windows, and the warped windows still end on the true match."""
    a, b, affine = _warped_pair(0.85, 0.0, seed=7)
    rng = np.random.default_rng(8)
    near = np.concatenate([np.stack([rng.uniform(3, 10, 100), rng.uniform(40, 200, 100)], -1),
                           np.stack([rng.uniform(40, 280, 100), rng.uniform(229, 236, 100)], -1)])
    truth = near @ affine[:, :2].T + affine[:, 2]
    start = truth + rng.normal(0, 1.0, near.shape)
    warp = np.broadcast_to(np.linalg.inv(affine[:, :2]), (1, len(near), 2, 2))
    end, ok, _ = track_pairs(kernel, [frame_pyramid(a, 3, 15)], [frame_pyramid(b, 3, 15)], a.shape, near[None],
                             start[None], np.ones(1), np.zeros(1), 3, 15, warp=warp)
    distance = np.linalg.norm(end[0] - truth, axis=1)
    # (with the reflected border's gradients: 0.07 px median, 0.27 px at the 95th percentile)
    assert ok[0].mean() > 0.9 and np.percentile(distance[ok[0]], 95) < 0.1, np.percentile(distance[ok[0]], [50, 95])


@pytest.mark.parametrize("native", [True, False])
def test_the_measurement_computes_jacobians_only_for_windows_that_are_warped(kernel, native):
    """The tracker gives `correct` a `warp` only where the operator's windows use it (`warps_windows`): with the
    kernel, not with OpenCV's calls (`native=False`), which track translated windows."""
    from tracker.config import TrackerConfig
    from tracker.tracker import Tracker

    class Recording(KLTOperator):
        def correct(self, sources, targets, uv_source, uv_reprojected, guided=False, visible=None, warp=None):
            self.warps.append(warp)
            return super().correct(sources, targets, uv_source, uv_reprojected, guided, visible, warp)

    operator = Recording(native=native)
    operator.warps = []
    assert operator.warps_windows == native and not KLTOperator(warp=False).warps_windows
    tracker = Tracker(TrackerConfig(), [200.0, 200.0, 160.0, 120.0], operator=operator)
    M = tracker.config.patches_per_frame
    a, b, _ = _warped_pair(1.05, 2.0)
    tracker.n = 2
    tracker.frame_index[:2] = [0, 1]
    tracker.images[:2] = [operator.prepare(np.repeat(g[..., None], 3, 2)) for g in (a, b)]
    tracker.uv[0] = torch.from_numpy(np.random.default_rng(0).uniform([40, 40], [280, 200], (M, 2)))
    tracker.inv_depth[0] = 0.5
    tracker.cam_from_world[1, :3, :3] = torch.from_numpy(cv2.Rodrigues(np.array([0.0, 0.0, 0.03]))[0])
    tracker._measure([(0, 1)])
    assert len(operator.warps) == 1
    if native:
        assert operator.warps[0].shape == (1, M, 2, 2) and np.isfinite(operator.warps[0]).all()
    else:
        assert operator.warps[0] is None
