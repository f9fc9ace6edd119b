"""The plane sweep's cost volume from the C++ kernel (`mvs.cost_volume`) against its OpenCV and numpy definition
(`mvs.cost_volume_reference`), and the whole sweep recovering a textured plane's depth along either path."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from nerfvo_method.dense import mvs


@pytest.fixture(scope="module")
def plane_sweep_kernel():
    module = mvs.load_plane_sweep()
    if module is None:
        pytest.skip("the C++ plane-sweep kernel did not build")
    return module


def _texture(seed: int, shape=(60, 80)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.5)


def _textured(reference: np.ndarray) -> np.ndarray:
    """Pixels whose window has grey-level spread (the others are never confident: `MVSConfig.min_texture`)."""
    return mvs.window_moments(reference, 9)[1] >= mvs.MVSConfig().min_texture


def _translations(shifts, sources: int) -> np.ndarray:
    H = np.zeros((len(shifts), sources, 3, 3))
    for p, (dx, dy) in enumerate(shifts):
        for s in range(sources):
            H[p, s] = [[1.0, 0.0, dx + s], [0.0, 1.0, dy - s], [0.0, 0.0, 1.0]]
    return H


def test_the_kernel_is_the_reference_where_no_sample_falls_between_pixels(plane_sweep_kernel):
    """Whole-pixel shifts, some past the border: no interpolation, so validity, the reflected window sums, ZNCC
    and the average over the valid sources are the reference's to float rounding, 2 where no source is valid."""
    reference, sources = _texture(0), [_texture(1), _texture(2)]
    H = _translations([(0, 0), (3, -2), (-5, 7), (60, 0)], 2)
    expected = mvs.cost_volume_reference(reference, sources, H, 9)
    got = mvs.cost_volume(reference, sources, H, 9, threads=1)
    textured = np.broadcast_to(_textured(reference), expected.shape)
    assert got.shape == expected.shape == (4, 60, 80) and got.dtype == np.float32
    np.testing.assert_array_equal(got == 2.0, expected == 2.0)
    assert (got[3] == 2.0).mean() > 0.7  # a shift past most of the image leaves most pixels without a source
    assert np.abs(got - expected)[textured].max() < 1e-4


def test_the_kernel_differs_from_the_reference_by_opencvs_sample_rounding_only(plane_sweep_kernel):
    """Fractional shifts and a turn: OpenCV's warp rounds sample positions to 1/32 px, the kernel interpolates
    exactly, which moves the cost by about 1e-3 (the median) and never by much."""
    reference, sources = _texture(3), [_texture(4), _texture(5), _texture(6)]
    H = _translations([(0.37, 0.61), (-2.2, 1.45), (4.8, -3.3)], 3)
    H[2, :, :2, :2] = cv2.getRotationMatrix2D((0, 0), 3.0, 1.02)[:, :2]
    expected = mvs.cost_volume_reference(reference, sources, H, 9)
    got = mvs.cost_volume(reference, sources, H, 9)
    textured = np.broadcast_to(_textured(reference), expected.shape)
    difference = np.abs(got - expected)[textured & (expected < 2.0)]
    assert np.median(difference) < 3e-3 and np.percentile(difference, 99) < 2e-2 and difference.max() < 0.1
    # the same result whatever the threads
    np.testing.assert_array_equal(mvs.cost_volume(reference, sources, H, 9, threads=1),
                                  mvs.cost_volume(reference, sources, H, 9, threads=3))


def test_either_path_finds_a_textured_planes_depth(plane_sweep_kernel):
    """A fronto-parallel textured plane 2 m in front of the reference, seen by two cameras beside it: both cost
    volumes give its depth within 1 % on most pixels, and confidence on nearly the same pixels."""
    h, w, f, depth = 120, 160, 120.0, 2.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    texture = _texture(7, (h + 80, w + 120))
    reference = texture[40:40 + h, 60:60 + w]
    sources, ref_from_src = [], []
    for baseline in (-0.1, 0.1):  # a camera `baseline` m to the right sees the plane shifted by f * baseline / depth
        shift = f * baseline / depth
        sources.append(cv2.warpAffine(texture, np.float32([[1, 0, -60 - shift], [0, 1, -40]]), (w, h),
                                      flags=cv2.INTER_LINEAR))
        pose = np.eye(4)
        pose[0, 3] = baseline
        ref_from_src.append(pose)
    results = {}
    for name, reference_cost in (("kernel", False), ("reference", True)):
        d, confident = mvs.plane_sweep(reference, sources, K, ref_from_src, (1.0, 4.0), reference_cost=reference_cost)
        good = confident & (np.abs(d - depth) < 0.01 * depth)
        assert good.mean() > 0.9, (name, confident.mean(), good.mean())
        results[name] = confident
    assert (results["kernel"] == results["reference"]).mean() > 0.99


def test_an_image_narrower_than_the_window_has_a_cost_volume_too(plane_sweep_kernel):
    """A 3-pixel-high strip and a 9-pixel window: the reference's cost volume (the kernel reflects its border only
    once), not an error."""
    reference, sources = _texture(8, (3, 40)), [_texture(9, (3, 40))]
    H = _translations([(0, 0), (1, 0)], 1)
    np.testing.assert_array_equal(mvs.cost_volume(reference, sources, H, 9),
                                  mvs.cost_volume_reference(reference, sources, H, 9))


@pytest.mark.parametrize("planes", [1, 3, 6, 48])
def test_the_kernel_picks_the_reference_s_winners_exactly(plane_sweep_kernel, planes):
    """Best plane (the first on a tie), its cost, its neighbours' and the best far plane's: numpy's argmin and masked
    minimum, bit for bit, over any number of threads, with ties, costs of 2 and too few planes for a far one."""
    rng = np.random.default_rng(planes)
    cost = rng.uniform(0.0, 2.0, (planes, 37, 53)).astype(np.float32)
    cost[:, :5] = np.round(cost[:, :5] * 4) / 4  # ties
    cost[:, 5:9] = 2.0  # no source saw these pixels
    expected = mvs.winners_reference(cost)
    for threads in (1, 2, 5):
        got = mvs.winners(cost, threads=threads)
        for name, a, b in zip(("best", "cost", "lower", "higher", "second"), got, expected, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape == (37, 53), name
            np.testing.assert_array_equal(a, b, err_msg=name)
    if planes <= 3:
        assert (expected[4] == 2.0).all()  # every plane lies beside the best one


def test_the_stereo_divides_a_large_image_to_its_size_limit():
    from nerfvo_method.dense.backends.mvs import stereo_factor

    assert [stereo_factor(w, h, 640) for w, h in ((320, 240), (640, 480), (641, 480), (1920, 1080), (1440, 1920))] \
        == [1, 1, 2, 3, 3]


def test_a_keyframe_over_the_size_limit_gets_the_prior_of_its_stereo_size_pixel_for_pixel():
    """A textured plane's keyframe and neighbours at 160x120, and the same at twice the size (each pixel doubled,
    intrinsics and patches to match): with `max_side` 80 both are matched at 80x60, and the large keyframe's prior is
    the small one's with each value covering its 2x2 pixels. The small one finds the plane."""
    from nerfvo_method.dense.backend import PriorInputs
    from nerfvo_method.dense.backends.mvs import compute
    from tracker.keyframe import Keyframe

    h, w, f, depth = 60, 80, 60.0, 2.0
    texture = np.clip(_texture(11, (h + 40, w + 60)) * 1.0, 0, 255)
    rng = np.random.default_rng(5)
    uv = rng.uniform([5, 5], [w - 6, h - 6], (64, 2))

    def keyframe(k: int, baseline: float, scale: int) -> Keyframe:
        shift = f * baseline / depth
        grey = cv2.warpAffine(texture, np.float32([[1, 0, -30 - shift], [0, 1, -20]]), (w, h), flags=cv2.INTER_LINEAR)
        image = np.repeat(np.repeat(np.round(grey).astype(np.uint8), scale, 0), scale, 1)
        pose = np.eye(4)
        pose[0, 3] = baseline
        centre = lambda c: (c + 0.5) * scale - 0.5  # noqa: E731
        return Keyframe(k, float(k), np.repeat(image[..., None], 3, 2),
                        np.array([f * scale, f * scale, centre(w / 2), centre(h / 2)]), pose,
                        (uv + 0.5) * scale - 0.5, np.full(len(uv), depth))

    config = mvs.MVSConfig(max_side=80)
    priors = [compute(keyframe(0, 0.0, s), PriorInputs([keyframe(1, -0.4, s), keyframe(2, 0.4, s)], mvs=config))
              for s in (1, 2)]
    small, large = priors
    assert small.depth.shape == (h, w) and large.depth.shape == (2 * h, 2 * w)
    good = small.depth_confidence & (np.abs(small.depth - depth) < 0.02 * depth)
    assert good.mean() > 0.5, (small.depth_confidence.mean(), good.mean())
    doubled = lambda x: np.repeat(np.repeat(x, 2, 0), 2, 1)  # noqa: E731
    for name in ("depth", "depth_confidence", "normal", "normal_confidence"):
        np.testing.assert_array_equal(getattr(large, name), doubled(getattr(small, name)), err_msg=name)
