from __future__ import annotations

import pytest
import torch

from tracker.bundle_adjustment import BAProblem, bundle_adjust
from tracker.lie import inverse, se3_exp
from tracker.native_kernels import DISABLE_ENV, EXTENSION, load_kernels
from tracker.projective import transfer


def _synthetic_problem(F=6, M=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([250.0, 250.0, 160.0, 120.0], dtype=torch.float64)
    # Cameras along a sideways line, looking at points 2-4 m away (cam_from_world).
    world_from_cam = torch.eye(4, dtype=torch.float64).repeat(F, 1, 1)
    world_from_cam[:, 0, 3] = torch.arange(F, dtype=torch.float64) * 0.1
    world_from_cam[:, :3, :3] = se3_exp(torch.cat([torch.zeros(F, 3), torch.randn(F, 3, generator=g) * 0.02], 1).double())[:, :3, :3]
    cam_from_world = inverse(world_from_cam)
    uv = torch.rand(F * M, 2, generator=g, dtype=torch.float64) * torch.tensor([300.0, 220.0]) + 10
    inv_depth = 1.0 / (2.0 + 2.0 * torch.rand(F * M, generator=g, dtype=torch.float64))
    patch_frame = torch.arange(F).repeat_interleave(M)
    edge_patch, edge_frame = [], []
    for k in range(F * M):
        for j in range(F):
            if j != patch_frame[k]:
                edge_patch.append(k)
                edge_frame.append(j)
    edge_patch, edge_frame = torch.tensor(edge_patch), torch.tensor(edge_frame)
    target, _, _ = transfer(cam_from_world[patch_frame[edge_patch]], cam_from_world[edge_frame], uv[edge_patch],
                            inv_depth[edge_patch], K)
    return K, cam_from_world, uv, inv_depth, patch_frame, edge_patch, edge_frame, target


def test_ba_recovers_poses_and_depths_from_noisy_starts():
    K, poses, uv, inv_depth, patch_frame, edge_patch, edge_frame, target = _synthetic_problem()
    F = poses.shape[0]
    pose_free = torch.ones(F, dtype=torch.bool)
    pose_free[:2] = False  # gauge: the first pose fixes rotation/translation, the second the scale
    problem = BAProblem(K, uv, patch_frame, edge_patch, edge_frame, target, torch.ones_like(target), pose_free,
                        torch.ones(len(inv_depth), dtype=torch.bool))
    g = torch.Generator().manual_seed(5)
    noisy = poses.clone()
    noisy[2:] = se3_exp(torch.randn(F - 2, 6, generator=g, dtype=torch.float64) * 0.02) @ poses[2:]
    noisy_depth = inv_depth * (1 + 0.2 * torch.randn(len(inv_depth), generator=g, dtype=torch.float64)).clamp(0.5, 1.5)
    est_poses, est_depth, _ = bundle_adjust(problem, noisy, noisy_depth, iterations=15, ep=1e-6)
    assert (est_poses[:, :3, 3] - poses[:, :3, 3]).abs().max() < 1e-4
    assert (est_poses[:, :3, :3] - poses[:, :3, :3]).abs().max() < 1e-5
    assert ((est_depth - inv_depth).abs() / inv_depth).max() < 1e-3
    # Noisy start was far from it.
    assert ((noisy_depth - inv_depth).abs() / inv_depth).max() > 0.1


def test_ba_downweights_outliers():
    K, poses, uv, inv_depth, patch_frame, edge_patch, edge_frame, target = _synthetic_problem(seed=1)
    F = poses.shape[0]
    g = torch.Generator().manual_seed(2)
    bad = torch.rand(len(target), generator=g) < 0.1
    corrupted = target.clone()
    corrupted[bad] += torch.randn(int(bad.sum()), 2, generator=g, dtype=torch.float64) * 20
    pose_free = torch.ones(F, dtype=torch.bool)
    pose_free[:2] = False
    problem = BAProblem(K, uv, patch_frame, edge_patch, edge_frame, corrupted, torch.ones_like(target), pose_free,
                        torch.ones(len(inv_depth), dtype=torch.bool))
    noisy = se3_exp(torch.randn(F, 6, generator=g, dtype=torch.float64) * 0.01) @ poses
    noisy[:2] = poses[:2]
    est, _, _ = bundle_adjust(problem, noisy, inv_depth.clone(), iterations=20, ep=1e-6, huber=1.0)
    assert (est[:, :3, 3] - poses[:, :3, 3]).abs().max() < 5e-3


def _skip_without_kernels(use_kernels: bool) -> None:
    if use_kernels and load_kernels() is None:
        pytest.skip("the C++ bundle adjustment kernel did not build here (see the install's native-build.log)")


def _perturbed(poses: torch.Tensor, seed: int, sigma: float = 0.01) -> tuple[torch.Tensor, torch.Generator]:
    """The poses with a random left SE(3) perturbation each, and the generator for further draws."""
    g = torch.Generator().manual_seed(seed)
    return se3_exp(torch.randn(poses.shape[0], 6, generator=g, dtype=torch.float64) * sigma) @ poses, g


def hard_problem() -> tuple[BAProblem, torch.Tensor, torch.Tensor]:
    """(problem, cam_from_world, inv_depth): 7 frames started off the truth, random weights, fixed poses and depths,
    an edge behind its camera (invalid), one with a large residual (robust weight), one beyond 128 px and one not
    finite (both invalid)."""
    K, poses, uv, inv_depth, patch_frame, edge_patch, edge_frame, target = _synthetic_problem(F=7, M=25, seed=3)
    noisy, g = _perturbed(poses, seed=4)
    depth = inv_depth * (1 + 0.1 * torch.randn(len(inv_depth), generator=g, dtype=torch.float64))
    depth[0] = -0.5  # this patch's edges land behind their cameras
    target = target + torch.randn(target.shape, generator=g, dtype=torch.float64)
    target[3] += 60.0
    target[5] += 200.0
    target[6, 0] = float("nan")
    weight = torch.rand(target.shape, generator=g, dtype=torch.float64)
    weight[::7] = 0.0
    pose_free = torch.tensor([False, True, False, True, True, True, True])
    depth_free = torch.rand(len(depth), generator=g) > 0.2
    return BAProblem(K, uv, patch_frame, edge_patch, edge_frame, target, weight, pose_free, depth_free), noisy, depth


@pytest.mark.parametrize("use_kernels", [True, False], ids=["cpp", "torch"])
def test_pairwise_step_matches_the_per_edge_reference(use_kernels):
    """The step built per pose pair (Ji = -Jj Ad), with its per-edge work in C++ or in torch, equals the per-edge
    reference on `hard_problem`."""
    _skip_without_kernels(use_kernels)
    from tracker.bundle_adjustment import gauss_newton_step
    from tracker.bundle_adjustment_reference import gauss_newton_step_reference

    problem, noisy, depth = hard_problem()
    for kwargs in ({}, {"lm": 1e-3, "ep": 1e-6, "huber": 1.0}):
        fast = gauss_newton_step(problem, noisy, depth, use_kernels=use_kernels, **kwargs)
        slow = gauss_newton_step_reference(problem, noisy, depth, **kwargs)
        assert (fast[0] - slow[0]).abs().max() < 1e-10
        assert (fast[1] - slow[1]).abs().max() < 1e-10
        assert torch.isclose(fast[2], slow[2], rtol=1e-12)
        assert (fast[0] - noisy).abs().max() > 1e-4 and (fast[1] - depth).abs().max() > 1e-3  # it moved


@pytest.mark.parametrize("use_kernels", [True, False], ids=["cpp", "torch"])
@pytest.mark.parametrize("free", ["poses only", "depths only"])
def test_a_step_with_only_poses_or_only_depths_free_matches_the_reference(use_kernels, free):
    """The reduced system's edge cases: no depth variable (the coupling block is empty) or no pose variable (the
    depths alone, each on its own)."""
    _skip_without_kernels(use_kernels)
    from tracker.bundle_adjustment import gauss_newton_step
    from tracker.bundle_adjustment_reference import gauss_newton_step_reference

    K, poses, uv, inv_depth, patch_frame, edge_patch, edge_frame, target = _synthetic_problem(F=5, M=20, seed=6)
    noisy, g = _perturbed(poses, seed=7)
    depth = inv_depth * (1 + 0.1 * torch.randn(len(inv_depth), generator=g, dtype=torch.float64))
    pose_free = torch.tensor([False, True, True, True, True]) if free == "poses only" else torch.zeros(5, dtype=torch.bool)
    depth_free = torch.full((len(depth),), free == "depths only")
    problem = BAProblem(K, uv, patch_frame, edge_patch, edge_frame, target, torch.ones_like(target), pose_free,
                        depth_free)
    fast = gauss_newton_step(problem, noisy, depth, use_kernels=use_kernels)
    slow = gauss_newton_step_reference(problem, noisy, depth)
    assert (fast[0] - slow[0]).abs().max() < 1e-10 and (fast[1] - slow[1]).abs().max() < 1e-10
    moved = (fast[0] - noisy).abs().max() if free == "poses only" else (fast[1] - depth).abs().max()
    assert moved > 1e-4


def test_disabled_kernels_fall_back_to_torch(monkeypatch):
    monkeypatch.setattr(EXTENSION, "_state", {})
    monkeypatch.setenv(DISABLE_ENV, "torch")
    assert load_kernels() is None
    K, poses, uv, inv_depth, patch_frame, edge_patch, edge_frame, target = _synthetic_problem(F=4, M=10, seed=1)
    weight = torch.ones_like(target)
    problem = BAProblem(K, uv, patch_frame, edge_patch, edge_frame, target, weight,
                        torch.tensor([False, True, True, True]), torch.ones(len(inv_depth), dtype=torch.bool))
    poses_out, depth_out, _ = bundle_adjust(problem, poses, inv_depth * 1.1, iterations=3)
    assert torch.isfinite(poses_out).all() and torch.isfinite(depth_out).all()


@pytest.mark.parametrize("use_kernels", [True, False], ids=["cpp", "torch"])
def test_residual_norms_match_transfer(use_kernels):
    """The outlier gate's reprojection errors (C++ or torch) are the distances from `transfer`'s reprojections, per
    edge, with inf for an edge behind its camera and for a target that is not finite."""
    _skip_without_kernels(use_kernels)
    from tracker.bundle_adjustment import pair_transforms, residual_norms

    K, poses, uv, inv_depth, patch_frame, edge_patch, edge_frame, target = _synthetic_problem(F=5, M=20, seed=5)
    noisy, g = _perturbed(poses, seed=6)
    F = poses.shape[0]
    turn = torch.eye(4, dtype=torch.float64)
    turn[0, 0] = turn[2, 2] = -1.0
    noisy[4] = turn @ noisy[4]  # camera 4 turned round: the points it sees and its own lie behind the others
    depth = inv_depth.clone()
    target = target + 3 * torch.randn(target.shape, generator=g, dtype=torch.float64)
    target[7, 1] = float("nan")
    i = patch_frame[edge_patch]
    reprojected, _, _ = transfer(noisy[i], noisy[edge_frame], uv[edge_patch], depth[edge_patch], K)
    expected = (target - reprojected).norm(dim=-1)
    pair_j_from_i = pair_transforms(noisy)
    got = residual_norms(uv[edge_patch], depth[edge_patch], target, edge_frame * F + i, pair_j_from_i, K,
                         use_kernels=use_kernels)
    behind = (edge_frame == 4) | (i == 4)  # into camera 4, and its own patches into the others
    assert torch.isinf(got[behind]).all() and torch.isinf(got[7])
    ok = ~behind
    ok[7] = False
    assert (got[ok] - expected[ok]).abs().max() < 1e-9
    assert expected[ok].mean() > 1.0  # the poses were perturbed: the errors are not all zero
