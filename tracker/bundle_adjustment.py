"""Weighted Gauss-Newton bundle adjustment of poses and patch inverse depths with the Schur complement.

Variables: a left SE(3) update per free pose, one inverse depth per free patch. The depth block is diagonal, so it
is eliminated (Schur complement), the reduced pose system is solved by Cholesky, and the depths are back-substituted.

The system is built per pose pair rather than per edge: every edge from frame i into frame j shares j_from_i, and
its Jacobian for pose i is minus its Jacobian for pose j times Ad(j_from_i). So each edge contributes only its
pose-j terms (Jj^T W Jj, Jj^T W r, Jj^T W Jd, with `projective.target_jacobians`), summed per pair, and the pose-i
blocks follow per pair from the adjoint. `bundle_adjustment_reference.py` holds the per-edge version that this one is tested against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from tracker.lie import adjoint, inverse, se3_exp
from tracker.native_kernels import load_kernels
from tracker.projective import MIN_DEPTH, target_jacobians


@dataclass(frozen=True)
class BAProblem:
    """One bundle adjustment problem over a window (all tensors float64 unless said otherwise)."""

    intrinsics: torch.Tensor
    """(4,) fx fy cx cy"""
    uv: torch.Tensor
    """(K, 2) patch centres in their source frames"""
    patch_frame: torch.Tensor
    """(K,) long: index of each patch's source frame"""
    edge_patch: torch.Tensor
    """(E,) long: the patch of each edge"""
    edge_frame: torch.Tensor
    """(E,) long: the frame each edge reprojects into"""
    target: torch.Tensor
    """(E, 2) where the correspondence operator says the patch centre lies in the edge's frame"""
    weight: torch.Tensor
    """(E, 2) confidence of each correspondence"""
    pose_free: torch.Tensor
    """(F,) bool: poses that are optimised (the gauge and old poses are fixed)"""
    depth_free: torch.Tensor
    """(K,) bool: inverse depths that are optimised"""


def robust_weights(r: torch.Tensor, huber: float) -> torch.Tensor:
    """(E, 2) -> (E, 1) Huber weights on the residual's norm."""
    norm = r.norm(dim=-1, keepdim=True)
    return torch.where(norm <= huber, torch.ones_like(norm), huber / norm.clamp_min(1e-12))


def pair_transforms(cam_from_world: torch.Tensor) -> torch.Tensor:
    """(F, 4, 4) cam_from_world -> (F*F, 4, 4) j_from_i of every pair of frames, row j * F + i."""
    F = cam_from_world.shape[0]
    return (cam_from_world[:, None] @ inverse(cam_from_world)[None]).reshape(F * F, 4, 4)


def _project(uv: torch.Tensor, d: torch.Tensor, j_from_i: torch.Tensor, intrinsics: torch.Tensor,
             target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per edge: the patch centre uv (E, 2) at inverse depth d (E,) through j_from_i (E, 4, 4) -> (P (E, 3), the
    point times d in frame j, and the residual target - projection (E, 2)); the C++ kernel's `project`."""
    fx, fy, cx, cy = intrinsics
    ray = torch.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, torch.ones_like(d)], -1)  # (E, 3)
    P = (j_from_i[:, :3, :3] * ray[:, None, :]).sum(-1) + j_from_i[:, :3, 3] * d[:, None]  # (E, 3)
    X, Y, Z = P.unbind(-1)
    iz = 1.0 / torch.where(Z.abs() < 1e-6, torch.full_like(Z, 1e-6), Z)
    return P, target - torch.stack([fx * X * iz + cx, fy * Y * iz + cy], -1)


def _edge_terms(problem: BAProblem, j_from_i: torch.Tensor, inv_depth: torch.Tensor, huber: float):
    """Per edge: residual r (E, 2), weight w (E, 2) (zero where invalid), Jj (E, 2, 6) and Jd (E, 2); j_from_i is
    each edge's (E, 4, 4)."""
    k = problem.edge_patch
    d = inv_depth[k]  # (E,)
    t = j_from_i[:, :3, 3]  # (E, 3)
    P, r = _project(problem.uv[k], d, j_from_i, problem.intrinsics, problem.target)
    Z = P[:, 2]
    valid = (Z > MIN_DEPTH * d) & torch.isfinite(r).all(-1) & (r.norm(dim=-1) < 128)
    r = torch.where(valid[:, None], r, torch.zeros_like(r))
    w = problem.weight * robust_weights(r, huber) * valid[:, None]
    Jj, Jd = target_jacobians(torch.cat([P, d[:, None]], -1), t, problem.intrinsics)
    finite = valid & torch.isfinite(Jj).flatten(1).all(-1) & torch.isfinite(Jd).all(-1)
    Jj = torch.where(finite[:, None, None], Jj, torch.zeros_like(Jj))
    Jd = torch.where(finite[:, None], Jd, torch.zeros_like(Jd))
    return r, w, Jj, Jd


def variables(problem: BAProblem):
    """(pose_var (F,), free_poses (P,), depth_var (K,), free_depths (D,)): each pose's and depth's variable index,
    -1 where fixed."""
    F, K = problem.pose_free.shape[0], problem.depth_free.shape[0]
    pose_var = torch.full((F,), -1, dtype=torch.long)
    free_poses = torch.nonzero(problem.pose_free).flatten()
    pose_var[free_poses] = torch.arange(len(free_poses))
    depth_var = torch.full((K,), -1, dtype=torch.long)
    free_depths = torch.nonzero(problem.depth_free).flatten()
    depth_var[free_depths] = torch.arange(len(free_depths))
    return pose_var, free_poses, depth_var, free_depths


def solve(cam_from_world, inv_depth, free_poses, free_depths, B, gp, Ep, C, gd, lm: float, ep: float):
    """Solves the damped system B (P*P, 6, 6) pose blocks, gp (P, 6), Ep (P*D, 6) pose-depth blocks, C (D,) depth
    diagonal, gd (D,) by eliminating the depths (Schur complement) and back-substituting them; returns the updated
    (cam_from_world, inv_depth)."""
    P, D = len(free_poses), len(free_depths)
    Bm = B.view(P, P, 6, 6).permute(0, 2, 1, 3).reshape(6 * P, 6 * P)
    Em = Ep[: P * D].view(P, D, 6).permute(0, 2, 1).reshape(6 * P, D)
    return solve_dense(cam_from_world, inv_depth, free_poses, free_depths, Bm, gp.reshape(6 * P), Em, C[:D], gd[:D],
                       lm, ep)


def damped_solve(S: np.ndarray, y: np.ndarray, lm: float, ep: float) -> np.ndarray:
    """(S + diag(lm * diag(S) + ep))^-1 y for a symmetric S (n, n), y (n,): by Cholesky, or a least-squares step where
    the damped S is not positive definite (a degenerate window)."""
    S = S + np.diag(lm * np.diagonal(S) + ep)
    try:
        L = np.linalg.cholesky(S)
        return np.linalg.solve(L.T, np.linalg.solve(L, y))
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(S, y, rcond=None)[0]


def solve_dense(cam_from_world, inv_depth, free_poses, free_depths, Bm, g, Em, C, gd, lm: float, ep: float):
    """`solve` on the system as matrices: Bm (6P, 6P), g (6P,), Em (6P, D) the pose-depth coupling, C (D,), gd (D,)
    (pose variable v's rows 6v .. 6v + 5). The elimination and the solve run in numpy (CPU tensors): at a window's
    size (6P about 60) each of torch's operations costs more than its arithmetic."""
    P, D = len(free_poses), len(free_depths)
    new_poses, new_depth = cam_from_world.clone(), inv_depth.clone()
    Bm, g, Em, C, gd = (t.numpy() for t in (Bm, g, Em, C, gd))
    if D:
        Q = 1.0 / (C + lm * C + 1e-4)
    if P:
        if D:
            S = Bm - (Em * Q) @ Em.T
            y = g - Em @ (Q * gd)
        else:
            S, y = Bm, g
        dx = damped_solve(S, y, lm, ep)
        new_poses[free_poses] = se3_exp(torch.from_numpy(dx.reshape(P, 6))) @ cam_from_world[free_poses]
        if D:
            dd = Q * (gd - Em.T @ dx)
    elif D:
        dd = Q * gd
    if D:
        new_depth[free_depths] = (inv_depth[free_depths] + torch.from_numpy(dd)).clamp(1e-4, 20.0)
    return new_poses, new_depth


def _edge_system(problem: BAProblem, pair: torch.Tensor, pair_j_from_i: torch.Tensor, AdT: torch.Tensor,
                 inv_depth: torch.Tensor, huber: float):
    """The per-edge work of a step in torch (what `bundle_adjustment_edges.cpp`'s `edge_system` does): Hjj (NP, 6, 6)
    and gj (NP, 6) summed per pose pair (the rows of pair_j_from_i); per edge Ji^T W Jd, Jj^T W Jd (E, 6),
    Jd^T W Jd, Jd^T W r (E,);
    the cost sum(w r^2)."""
    r, w, Jj, Jd = _edge_terms(problem, pair_j_from_i[pair], inv_depth, huber)
    cost = (w * r * r).sum()
    wJj = w[..., None] * Jj  # (E, 2, 6)
    Hjj_e = (wJj[..., :, None] * Jj[..., None, :]).sum(1)  # (E, 6, 6)
    gj_e = (wJj * r[..., None]).sum(1)
    ej_e = (wJj * Jd[..., None]).sum(1)
    ei_e = -(AdT[pair] @ ej_e[..., None])[..., 0]
    C_e = (w * Jd * Jd).sum(-1)
    gd_e = (w * Jd * r).sum(-1)
    NP = pair_j_from_i.shape[0]
    Hjj = torch.zeros(NP, 6, 6, dtype=r.dtype).index_add_(0, pair, Hjj_e)
    gj = torch.zeros(NP, 6, dtype=r.dtype).index_add_(0, pair, gj_e)
    return Hjj, gj, ei_e, ej_e, C_e, gd_e, cost


def pair_blocks(AdT: torch.Tensor, Hjj: torch.Tensor, gj: torch.Tensor):
    """Per pose pair, the frame-i terms from the frame-j ones (AdT (NP, 6, 6), Hjj (NP, 6, 6), gj (NP, 6)): with
    Ji = -Jj Ad (Ad = Ad(j_from_i)), Hii = Ad^T Hjj Ad, Hij = -Ad^T Hjj, gi = -Ad^T gj. Returns (Hii, Hij, gi)."""
    Hij = -(AdT @ Hjj)
    Hii = -(Hij @ AdT.transpose(1, 2))
    gi = -(AdT @ gj[..., None])[..., 0]
    return Hii, Hij, gi


@dataclass(frozen=True)
class SystemLayout:
    """Where each term of a step lands in the reduced system: the index work that depends only on the problem's
    graph and free variables, not on the poses or depths, done once per `bundle_adjust` instead of every step."""

    k: torch.Tensor
    pair: torch.Tensor
    """(E,) the edge's pose pair: its row in the pairs (pair_i, pair_j) that have edges"""
    pair_i: torch.Tensor
    """(NP,) frame i of each pair that has edges, in the order of j * F + i"""
    pair_j: torch.Tensor
    """(NP,) frame j of each pair"""
    free_poses: torch.Tensor
    free_depths: torch.Tensor
    pose_rows: torch.Tensor
    """rows of B (P*P blocks) for [Hii[mi], Hjj[mj], Hij[both], Hji[both]]"""
    mi: torch.Tensor
    mj: torch.Tensor
    both: torch.Tensor
    grad_rows: torch.Tensor
    """rows of gp for [gi[mi], gj[mj]]"""
    vk: torch.Tensor
    """(E,) the depth variable of each edge's patch, -1 where fixed (mk: free)"""
    mk: torch.Tensor
    m_i: torch.Tensor
    m_j: torch.Tensor
    coupling_rows: torch.Tensor
    """rows of Ep (P*D) for [ei[m_i], ej[m_j]]"""
    pair_vi: torch.Tensor
    """(NP,) the pose variable of each pair's frame i (-1: fixed), for the C++ `reduced_system`"""
    pair_vj: torch.Tensor
    """(NP,) the same for frame j"""


def system_layout(problem: BAProblem, F: int) -> SystemLayout:
    k = problem.edge_patch
    i, j = problem.patch_frame[k], problem.edge_frame
    pose_var, free_poses, depth_var, free_depths = variables(problem)
    P, D = len(free_poses), len(free_depths)
    # Only the pairs of frames that have edges (sorted by j * F + i): a motion-only problem has F of the F * F.
    used, pair = torch.unique(j * F + i, return_inverse=True)
    pair_i, pair_j = used % F, torch.div(used, F, rounding_mode="floor")
    vi, vj = pose_var[pair_i], pose_var[pair_j]
    mi, mj = vi >= 0, vj >= 0
    both = mi & mj
    pose_rows = torch.cat([(vi * P + vi)[mi], (vj * P + vj)[mj], (vi * P + vj)[both], (vj * P + vi)[both]])
    grad_rows = torch.cat([vi[mi], vj[mj]])
    vk = depth_var[k]
    mk = vk >= 0
    evi, evj = pose_var[i], pose_var[j]
    m_i, m_j = (evi >= 0) & mk, (evj >= 0) & mk
    coupling_rows = torch.cat([(evi * D + vk)[m_i], (evj * D + vk)[m_j]])
    return SystemLayout(k, pair, pair_i, pair_j, free_poses, free_depths, pose_rows, mi, mj, both, grad_rows, vk, mk,
                        m_i, m_j, coupling_rows, vi, vj)


def gauss_newton_step(problem: BAProblem, cam_from_world: torch.Tensor, inv_depth: torch.Tensor,
                      lm: float = 1e-4, ep: float = 1.0, huber: float = 2.0, use_kernels: bool = True,
                      layout: SystemLayout | None = None):
    """One damped Gauss-Newton step. Returns the updated (cam_from_world, inv_depth) and the weighted cost before
    the step. `use_kernels`: the system built in C++ where it built (`native_kernels`: the per-edge terms and their
    assembly, one call), else in torch; the solve is torch's either way. `layout`:
    `system_layout(problem, F)`, computed here when not given."""
    F = cam_from_world.shape[0]
    dtype = cam_from_world.dtype
    lay = layout if layout is not None else system_layout(problem, F)
    k, pair = lay.k, lay.pair
    pair_j_from_i = cam_from_world[lay.pair_j] @ inverse(cam_from_world[lay.pair_i])  # (NP, 4, 4)
    AdT = adjoint(pair_j_from_i).transpose(1, 2)  # (NP, 6, 6)
    kernels = load_kernels() if use_kernels else None
    P, D = len(lay.free_poses), len(lay.free_depths)
    if kernels is not None:  # the whole system in one C++ pass
        Bm, g, Em, C, gd, cost = kernels.reduced_system(
            problem.uv[k], inv_depth[k], problem.target, problem.weight, pair, pair_j_from_i, AdT,
            problem.intrinsics, float(huber), MIN_DEPTH, lay.pair_vi, lay.pair_vj, lay.vk, P, D)
        new_poses, new_depth = solve_dense(cam_from_world, inv_depth, lay.free_poses, lay.free_depths, Bm, g, Em, C,
                                           gd, lm, ep)
        return new_poses, new_depth, cost
    Hjj, gj, ei_e, ej_e, C_e, gd_e, cost = _edge_system(problem, pair, pair_j_from_i, AdT, inv_depth, huber)
    Hii, Hij, gi = pair_blocks(AdT, Hjj, gj)

    mi, mj, both = lay.mi, lay.mj, lay.both
    B = torch.zeros(P * P, 6, 6, dtype=dtype)
    B.index_add_(0, lay.pose_rows, torch.cat([Hii[mi], Hjj[mj], Hij[both], Hij[both].transpose(1, 2)]))
    gp = torch.zeros(P, 6, dtype=dtype)
    gp.index_add_(0, lay.grad_rows, torch.cat([gi[mi], gj[mj]]))

    Ep = torch.zeros(P * max(D, 1), 6, dtype=dtype)
    C = torch.zeros(max(D, 1), dtype=dtype)
    gd = torch.zeros(max(D, 1), dtype=dtype)
    if D:
        mk = lay.mk
        C.index_add_(0, lay.vk[mk], C_e[mk])
        gd.index_add_(0, lay.vk[mk], gd_e[mk])
        Ep.index_add_(0, lay.coupling_rows, torch.cat([ei_e[lay.m_i], ej_e[lay.m_j]]))

    new_poses, new_depth = solve(cam_from_world, inv_depth, lay.free_poses, lay.free_depths, B, gp, Ep, C, gd, lm, ep)
    return new_poses, new_depth, cost


def residual_norms(uv: torch.Tensor, inv_depth: torch.Tensor, target: torch.Tensor, pair: torch.Tensor,
                   pair_j_from_i: torch.Tensor, intrinsics: torch.Tensor, use_kernels: bool = True) -> torch.Tensor:
    """(E,) pixels between each edge's reprojection and its target, inf where the point lands within MIN_DEPTH of
    the camera plane or behind it (the projection of `_edge_terms`).

    uv (E, 2) the patch centres in their source frames, inv_depth (E,), target (E, 2), pair (E,) long: the row of
    pair_j_from_i (pairs, 4, 4) that takes each edge's source frame into its target frame; intrinsics (4,)."""
    kernels = load_kernels() if use_kernels else None
    if kernels is not None and hasattr(kernels, "residual_norms"):
        return kernels.residual_norms(uv, inv_depth, target, pair, pair_j_from_i, intrinsics, MIN_DEPTH)
    P, residual = _project(uv, inv_depth, pair_j_from_i[pair], intrinsics, target)
    r = residual.norm(dim=-1)
    return torch.where((P[:, 2] > MIN_DEPTH * inv_depth) & torch.isfinite(r), r, torch.full_like(r, float("inf")))


def bundle_adjust(problem: BAProblem, cam_from_world: torch.Tensor, inv_depth: torch.Tensor, iterations: int = 2,
                  **kwargs):
    """Runs `iterations` Gauss-Newton steps; returns (cam_from_world, inv_depth, cost of the last linearisation)."""
    cost = torch.tensor(0.0)
    layout = system_layout(problem, cam_from_world.shape[0])
    for _ in range(iterations):
        cam_from_world, inv_depth, cost = gauss_newton_step(problem, cam_from_world, inv_depth, layout=layout, **kwargs)
    return cam_from_world, inv_depth, cost
