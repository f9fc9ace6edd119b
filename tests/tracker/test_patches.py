"""Patch selection: gradient-biased, passing over edges and stripes (the aperture problem)."""

import numpy as np

from tracker.patches import image_gradients, select_patches, texture_isotropy, texture_isotropy_at


def _stripes_and_blobs(h=120, w=160, seed=0):
    """Left half: vertical stripes (strong gradient, one direction); right half: smoothed random texture."""
    import cv2

    rng = np.random.default_rng(seed)
    image = np.zeros((h, w), np.float32)
    u = np.arange(w // 2)
    image[:, : w // 2] = np.where((u // 3) % 2 == 0, 230.0, 20.0)[None, :]
    blobs = cv2.GaussianBlur(rng.uniform(0, 255, (h, w - w // 2)).astype(np.float32), (0, 0), 1.5)
    image[:, w // 2 :] = 128 + (blobs - blobs.mean()) * 2.0
    return image


def test_isotropy_is_zero_on_stripes_and_high_on_random_texture():
    image = _stripes_and_blobs()
    ratio = texture_isotropy(*image_gradients(image), 15)
    assert ratio[20:100, 15:60].max() < 0.01
    assert np.median(ratio[20:100, 100:145]) > 0.3


def test_gradient_selection_prefers_texture_over_stronger_stripes():
    image = _stripes_and_blobs()
    w = image.shape[1]
    rng = np.random.default_rng(1)
    plain = select_patches(image, 40, np.random.default_rng(1), "gradient")
    # Without the isotropy test the stripes (the largest gradients) take most patches.
    assert (plain[:, 0] < w // 2 - 8).mean() > 0.5
    picked = select_patches(image, 40, rng, "gradient", min_isotropy=0.05, window=15)
    away_from_seam = (picked[:, 0] < w // 2 - 8) | (picked[:, 0] > w // 2 + 8)
    assert (picked[away_from_seam, 0] > w // 2).all()
    assert len(picked) == 40


def test_isotropy_falls_back_to_gradient_when_only_stripes_remain():
    image = _stripes_and_blobs()[:, :80].copy()
    picked = select_patches(image, 30, np.random.default_rng(2), "gradient", min_isotropy=0.05, window=15)
    assert len(picked) == 30
    assert np.isfinite(picked).all()


def test_isotropy_at_points_matches_the_full_image_filter_to_the_border():
    """The integral-image version at sampled points equals the box-filtered full image, also where the window
    reaches past the border (OpenCV's reflected border) and for other window sizes."""
    image = _stripes_and_blobs(seed=3)
    gx, gy = image_gradients(image)
    h, w = image.shape
    rng = np.random.default_rng(4)
    u = np.concatenate([rng.integers(0, w, 300), [0, w - 1, 0, w - 1]])
    v = np.concatenate([rng.integers(0, h, 300), [0, 0, h - 1, h - 1]])
    for window in (15, 7, 21):
        full = texture_isotropy(gx, gy, window)[v, u]
        assert np.abs(texture_isotropy_at(gx, gy, window, u, v) - full).max() < 1e-4
