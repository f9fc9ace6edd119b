from __future__ import annotations

import numpy as np
import pytest

from nerfvo_method.dense.alignment import align, trim_outliers
from nerfvo_method.dense.normals import normals_from_depth
from nerfvo_method.dense.registry import dense_prior
from tracker.keyframe import Keyframe


def _scene(seed=0, n=300):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:60, 0:80]
    gt = 1.0 + 0.02 * xx + 0.01 * yy + 0.3 * np.sin(xx / 9.0)
    uv = np.stack([rng.uniform(0, 79, n), rng.uniform(0, 59, n)], 1)
    sparse = gt[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    return gt, uv, sparse


@pytest.mark.parametrize("method", ["least-squares", "gaussian-relaxed"])
def test_exact_alignments_recover_an_affine_distortion(method):
    gt, uv, sparse = _scene()
    dense = (gt - 0.4) / 2.5  # a prediction off by scale and shift
    aligned = align(method, dense, uv, sparse, trim=False)
    assert np.abs(aligned - gt).max() < 1e-5


def test_gaussian_moment_matching_is_close_with_enough_patches():
    gt, uv, sparse = _scene(n=2000)
    aligned = align("gaussian", (gt - 0.4) / 2.5, uv, sparse, trim=False)
    assert np.mean(np.abs(aligned - gt) / gt) < 0.01
    assert np.mean(np.abs(align("none", (gt - 0.4) / 2.5, uv, sparse) - gt) / gt) > 0.3


def test_min_max_maps_the_range():
    gt, uv, sparse = _scene()
    aligned = align("min-max", gt * 3.0, uv, sparse, trim=False)
    assert np.isclose(aligned.min(), sparse.min(), atol=1e-5) and aligned.max() <= gt.max() * 1.05


def test_trimming_rejects_outlier_patches():
    gt, uv, sparse = _scene()
    corrupted = sparse.copy()
    corrupted[:10] *= 8.0  # a few wildly wrong patch depths
    assert trim_outliers(corrupted)[:10].sum() == 0
    trimmed = align("least-squares", gt / 2.0, uv, corrupted, trim=True)
    untrimmed = align("least-squares", gt / 2.0, uv, corrupted, trim=False)
    assert np.mean(np.abs(trimmed - gt) / gt) < 0.5 * np.mean(np.abs(untrimmed - gt) / gt)


def test_normals_of_a_tilted_plane():
    h, w = 40, 50
    K = np.array([50.0, 50.0, 24.5, 19.5])
    v, u = np.mgrid[0:h, 0:w].astype(float)
    # Plane n . X = 2 with n = normalised (0, -0.5, -1) (facing the camera, tilted up).
    n = np.array([0.0, -0.5, -1.0]) / np.linalg.norm([0.0, -0.5, -1.0])
    ray = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones_like(u)], -1)
    depth = -2.0 / (ray @ n)
    normals, valid = normals_from_depth(depth, K)
    assert valid[2:-2, 2:-2].all()
    assert np.allclose(normals[2:-2, 2:-2], n, atol=1e-4)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from dataparsers.detect import open_stream
    from dataparsers.synthetic.writer import generate_sequence

    return open_stream(generate_sequence(tmp_path_factory.mktemp("mvs") / "s", 41, 160, 120, seed=0))


def test_mvs_is_accurate_over_most_pixels(room):
    poses, K = room.gt_poses(), room.intrinsics.as_array()

    def view(i):
        rng = np.random.default_rng(i)
        uv = np.stack([rng.uniform(4, 155, 96), rng.uniform(4, 115, 96)], 1)
        depth = room.gt_depth(i)
        return Keyframe(i, float(i), room.image(i), K, poses[i], uv, depth[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)])

    prior = dense_prior("mvs", view(20), [view(j) for j in (0, 10, 30, 40)])
    gt = room.gt_depth(20)
    c = prior.depth_confidence & (gt > 0)
    assert c.mean() > 0.5
    assert np.mean(np.abs(prior.depth[c] - gt[c]) / gt[c]) < 0.05
    assert prior.normal_confidence.any()
    # Normals face the camera.
    n = prior.normal[prior.normal_confidence]
    assert (n[:, 2] < 0).mean() > 0.95


def _plane_views(normal, distance, seed=0, w=160, h=120, f=120.0):
    """A randomly textured plane n . X = distance (reference camera frame, OpenCV axes) seen by the reference camera
    (the identity) and four cameras translated by up to 20 cm: images by the plane's homography, the reference's
    ground-truth depth, and 96 patch depths sampled from it."""
    import cv2

    rng = np.random.default_rng(seed)
    K4 = np.array([f, f, w / 2 - 0.5, h / 2 - 0.5])
    K = np.array([[f, 0, K4[2]], [0, f, K4[3]], [0, 0, 1.0]])
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    # The texture: blurred noise, in a canvas larger than the image so that the sources see texture at their borders.
    big = cv2.GaussianBlur(rng.uniform(0, 255, (3 * h, 3 * w)).astype(np.float32), (0, 0), 1.2)
    big = cv2.normalize(big, None, 0, 255, cv2.NORM_MINMAX)
    shift = np.array([[1, 0, w], [0, 1, h], [0, 0, 1.0]])  # reference pixel -> canvas pixel

    def render(t):
        # x_src ~ K (I - t n^T / d) K^-1 x_ref for the plane, so canvas -> source is that after canvas -> reference.
        H = K @ (np.eye(3) - np.outer(t, n) / distance) @ np.linalg.inv(K) @ np.linalg.inv(shift)
        grey = cv2.warpPerspective(big, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        return np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[..., None], 3, -1)

    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(u - K4[2]) / f, (v - K4[3]) / f, np.ones_like(u)], -1)
    depth = distance / (rays @ n)
    uv = np.stack([rng.uniform(4, w - 5, 96), rng.uniform(4, h - 5, 96)], 1)
    patch_depth = depth[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]

    def view(t):
        pose = np.eye(4)
        pose[:3, 3] = t
        return Keyframe(0, 0.0, render(np.asarray(t, float)), K4, pose, uv, patch_depth)

    offsets = [(-0.2, 0.0, 0.0), (-0.1, 0.03, 0.0), (0.1, -0.03, 0.0), (0.2, 0.0, 0.02)]
    return view((0.0, 0.0, 0.0)), [view(t) for t in offsets], depth, -n


@pytest.mark.parametrize("normal", [(0.0, 0.0, 1.0), (0.35, -0.25, 1.0)], ids=["fronto-parallel", "slanted"])
def test_mvs_recovers_a_rendered_plane_and_its_normal(normal):
    reference, sources, depth, facing = _plane_views(normal, 2.0)
    prior = dense_prior("mvs", reference, sources)
    c = prior.depth_confidence
    assert c.mean() > 0.9
    assert np.median(np.abs(prior.depth[c] - depth[c]) / depth[c]) < 0.01
    assert np.mean(np.abs(prior.depth[c] - depth[c]) / depth[c]) < 0.02
    nc = prior.normal_confidence
    assert nc.mean() > 0.6
    angle = np.degrees(np.arccos(np.clip(prior.normal[nc] @ facing, -1, 1)))
    assert angle.mean() < 3.0  # measured 0.3 and 1.9 degrees (median blur and +-3 px differences: 1.4 and 5.3)
