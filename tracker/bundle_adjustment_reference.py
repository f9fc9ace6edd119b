"""The slow reference of `bundle_adjustment.gauss_newton_step`: every edge's Jacobians and Hessian blocks formed one
by one (batched 2x6 and 6x6 products) and added into the system; the fast step is tested against it.
"""

from __future__ import annotations

import torch

from tracker.bundle_adjustment import BAProblem, robust_weights, solve, variables
from tracker.projective import MIN_DEPTH, transfer, transfer_jacobians


def residuals(problem: BAProblem, cam_from_world: torch.Tensor, inv_depth: torch.Tensor):
    """Returns r = target - reprojection (E, 2), a validity mask (E,), and what the Jacobians need."""
    k = problem.edge_patch
    i = problem.patch_frame[k]
    j = problem.edge_frame
    uv_j, point_j, j_from_i = transfer(cam_from_world[i], cam_from_world[j], problem.uv[k], inv_depth[k],
                                       problem.intrinsics)
    r = problem.target - uv_j
    valid = (point_j[:, 2] > MIN_DEPTH * point_j[:, 3]) & torch.isfinite(r).all(-1) & (r.norm(dim=-1) < 128)
    return r, valid, point_j, j_from_i


def gauss_newton_step_reference(problem: BAProblem, cam_from_world: torch.Tensor, inv_depth: torch.Tensor,
                                lm: float = 1e-4, ep: float = 1.0, huber: float = 2.0):
    """One damped Gauss-Newton step, as `bundle_adjustment.gauss_newton_step`."""
    r, valid, point_j, j_from_i = residuals(problem, cam_from_world, inv_depth)
    Ji, Jj, Jd = transfer_jacobians(point_j, j_from_i, problem.intrinsics)
    r = torch.where(valid[:, None], r, torch.zeros_like(r))  # (first: a non-finite residual would poison w)
    w = problem.weight * robust_weights(r, huber) * valid[:, None]
    cost = (w * r * r).sum()

    pose_var, free_poses, depth_var, free_depths = variables(problem)
    P, D = len(free_poses), len(free_depths)

    k = problem.edge_patch
    vi = pose_var[problem.patch_frame[k]]
    vj = pose_var[problem.edge_frame]
    vk = depth_var[k]
    wJi, wJj, wJd = w[..., None] * Ji, w[..., None] * Jj, w * Jd  # (E, 2, 6), (E, 2, 6), (E, 2)

    B = torch.zeros(P * P, 6, 6, dtype=r.dtype)
    Ep = torch.zeros(P * max(D, 1), 6, dtype=r.dtype)
    C = torch.zeros(max(D, 1), dtype=r.dtype)
    gp = torch.zeros(P, 6, dtype=r.dtype)
    gd = torch.zeros(max(D, 1), dtype=r.dtype)

    mi, mj, mk = vi >= 0, vj >= 0, vk >= 0
    Hii = Ji.transpose(1, 2) @ wJi
    Hjj = Jj.transpose(1, 2) @ wJj
    Hij = Ji.transpose(1, 2) @ wJj
    both = mi & mj
    B.index_add_(
        0,
        torch.cat([(vi * P + vi)[mi], (vj * P + vj)[mj], (vi * P + vj)[both], (vj * P + vi)[both]]),
        torch.cat([Hii[mi], Hjj[mj], Hij[both], Hij[both].transpose(1, 2)]),
    )
    gp.index_add_(0, vi[mi], (wJi.transpose(1, 2) @ r[..., None])[..., 0][mi])
    gp.index_add_(0, vj[mj], (wJj.transpose(1, 2) @ r[..., None])[..., 0][mj])
    if D:
        C.index_add_(0, vk[mk], (wJd * Jd).sum(-1)[mk])
        gd.index_add_(0, vk[mk], (wJd * r).sum(-1)[mk])
        m = mi & mk
        Ep.index_add_(0, (vi * D + vk)[m], (Ji.transpose(1, 2) @ wJd[..., None])[..., 0][m])
        m = mj & mk
        Ep.index_add_(0, (vj * D + vk)[m], (Jj.transpose(1, 2) @ wJd[..., None])[..., 0][m])

    new_poses, new_depth = solve(cam_from_world, inv_depth, free_poses, free_depths, B, gp, Ep, C, gd, lm, ep)
    return new_poses, new_depth, cost
