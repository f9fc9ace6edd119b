"""Bundle adjustment of a whole sequence: the step of `bundle_adjustment.gauss_newton_step` (the reference it is
tested against) with the reduced pose system kept sparse.

The window's step builds the pose-depth coupling as a dense (6P, D) matrix, which is right at a window's size (P
about 10, D about 2500) and impossible over a sequence (P in the thousands, D = 96 P). Here the coupling is a block
sparse matrix of (6, 1) blocks, one per (pose, patch) that an edge joins: a patch couples its own frame and the
frames it was measured in, so the Schur complement is banded in time. Its blocks are summed per patch by the C++
kernel's `schur_blocks` (else by scipy's block-sparse product), and it is factorised dense up to 500 frames, as a band
beyond. The sparsity
pattern depends on the graph alone and is computed once per problem (`sparse_layout`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from tracker.bundle_adjustment import (BAProblem, SystemLayout, _edge_system, damped_solve, pair_blocks, system_layout,
                                       variables)
from tracker.lie import adjoint, inverse, se3_exp
from tracker.native_kernels import load_kernels
from tracker.projective import MIN_DEPTH

DENSE_SOLVE = 3000
"""Reduced systems up to this size (6 free poses a frame: 500 frames) are solved dense (Cholesky, as the window's),
larger ones by banded Cholesky (`_banded_damped_solve`)."""
BAND_FRACTION = 0.5
"""Larger systems whose band (after reordering) is at most this fraction of their size are solved as a band, others
by sparse LU."""
EDGE_CHUNK = 200_000
"""Edges whose per-edge terms are formed at once in torch, where the C++ kernel is not built (about 1 kB an edge)."""


@dataclass(frozen=True)
class SparseLayout:
    """The sparsity pattern of a problem's reduced system (block rows in pose variables)."""

    base: SystemLayout
    P: int
    D: int
    block_key: np.ndarray
    """(NB,) the reduced system's blocks (row * P + col) that are not zero, ascending: those of the pose system and
    of every pair of poses that share a patch"""
    block_of_term: np.ndarray
    """(4 NP',) the block each pair term [Hii[mi], Hjj[mj], Hij[both], Hji[both]] adds to"""
    coupling_pose: np.ndarray
    """(NC,) the pose variable of each (pose, patch) coupling block (ascending by pose, then patch)"""
    coupling_depth: np.ndarray
    """(NC,) its depth variable"""
    coupling_of_term: np.ndarray
    """(m_i + m_j,) the coupling block each edge term [ei[m_i], ej[m_j]] adds to"""
    mirror: np.ndarray
    """(NB,) the block of each block's transpose (col * P + row)"""
    by_patch: np.ndarray
    """(NC,) the coupling blocks in the order of their patch (for `schur_blocks`)"""
    patch_start: np.ndarray
    """(D + 1,) where each patch's blocks start in that order"""
    edge_i_var: np.ndarray
    """(E,) each edge's source pose variable (-1: fixed)"""
    edge_j_var: np.ndarray
    edge_depth_var: np.ndarray


def sparse_layout(problem: BAProblem, F: int) -> SparseLayout:
    import scipy.sparse as sp

    base = system_layout(problem, F)
    pose_var, _, depth_var, _ = variables(problem)
    P, D = len(base.free_poses), len(base.free_depths)
    vi, vj = base.pair_vi.numpy(), base.pair_vj.numpy()
    mi, mj = vi >= 0, vj >= 0
    both = mi & mj
    rows = np.concatenate([vi[mi], vj[mj], vi[both], vj[both]])
    cols = np.concatenate([vi[mi], vj[mj], vj[both], vi[both]])
    k = problem.edge_patch.numpy()
    vk = depth_var.numpy()[k]
    evi = pose_var.numpy()[problem.patch_frame.numpy()[k]]
    evj = pose_var.numpy()[problem.edge_frame.numpy()]
    m_i, m_j = (evi >= 0) & (vk >= 0), (evj >= 0) & (vk >= 0)
    pose = np.concatenate([evi[m_i], evj[m_j]])
    depth = np.concatenate([vk[m_i], vk[m_j]])
    key, coupling_of_term = np.unique(pose * max(D, 1) + depth, return_inverse=True)
    coupling_pose, coupling_depth = key // max(D, 1), key % max(D, 1)
    # The poses that share a patch: the pattern of coupling coupling^T.
    pattern = sp.csr_matrix((np.ones(len(key)), (coupling_pose, coupling_depth)), shape=(P, max(D, 1)))
    shared = (pattern @ pattern.T).tocoo()
    block_key = np.union1d(rows * P + cols, shared.row.astype(np.int64) * P + shared.col)
    mirror = np.searchsorted(block_key, (block_key % max(P, 1)) * P + block_key // max(P, 1))
    by_patch = np.lexsort((coupling_pose, coupling_depth))
    patch_start = np.searchsorted(coupling_depth[by_patch], np.arange(D + 1))
    return SparseLayout(base, P, D, block_key, np.searchsorted(block_key, rows * P + cols), coupling_pose,
                        coupling_depth, coupling_of_term, mirror, by_patch, patch_start, evi, evj, vk)


def _edge_terms(problem: BAProblem, lay: SystemLayout, pair_j_from_i, AdT, inv_depth, huber: float,
                use_kernels: bool):
    """Hjj (NP, 6, 6), gj (NP, 6) summed per pose pair; per edge ei, ej (E, 6), C, gd (E,); the cost: the C++
    kernel's `edge_system` where it built, else `bundle_adjustment._edge_system` in chunks of EDGE_CHUNK edges."""
    kernels = load_kernels() if use_kernels else None
    if kernels is not None and hasattr(kernels, "edge_system"):
        k = lay.k
        Hjj, gj, ei, ej, C, gd, cost = kernels.edge_system(problem.uv[k], inv_depth[k], problem.target,
                                                           problem.weight, lay.pair, pair_j_from_i, AdT,
                                                           problem.intrinsics, float(huber), MIN_DEPTH)
        return Hjj, gj, ei, ej, C, gd, float(cost)
    NP = pair_j_from_i.shape[0]
    Hjj = torch.zeros(NP, 6, 6, dtype=torch.float64)
    gj = torch.zeros(NP, 6, dtype=torch.float64)
    per_edge, cost = [], 0.0
    E = len(problem.edge_patch)
    for start in range(0, E, EDGE_CHUNK):
        part = slice(start, min(E, start + EDGE_CHUNK))
        chunk = BAProblem(problem.intrinsics, problem.uv, problem.patch_frame, problem.edge_patch[part],
                          problem.edge_frame[part], problem.target[part], problem.weight[part], problem.pose_free,
                          problem.depth_free)
        h, g, ei, ej, C, gd, c = _edge_system(chunk, lay.pair[part], pair_j_from_i, AdT, inv_depth, huber)
        Hjj += h
        gj += g
        per_edge.append((ei, ej, C, gd))
        cost += float(c)
    if not per_edge:
        return Hjj, gj, torch.zeros(0, 6), torch.zeros(0, 6), torch.zeros(0), torch.zeros(0), 0.0
    ei, ej, C, gd = (torch.cat(t) for t in zip(*per_edge))
    return Hjj, gj, ei, ej, C, gd, cost


def _bsr(blocks: np.ndarray, block_rows: np.ndarray, block_cols: np.ndarray, shape: tuple[int, int]):
    """A scipy BSR matrix of `blocks` (N, r, c) at block rows / columns (N,), sorted by row then column."""
    import scipy.sparse as sp

    r = blocks.shape[1]
    indptr = np.searchsorted(block_rows, np.arange(shape[0] // r + 1))
    return sp.bsr_matrix((blocks, block_cols, indptr), shape=shape, blocksize=blocks.shape[1:])


def _banded_damped_solve(S, y: np.ndarray) -> np.ndarray:
    """S^-1 y for the damped reduced system S (scipy sparse, symmetric): reordered by reverse Cuthill-McKee, then by
    banded Cholesky (LAPACK's pbsv, O(n b^2)) where the band is at most BAND_FRACTION of the size, else by sparse
    LU; a least-squares step where S is not positive definite. (A window that keeps old keyframes for hundreds of
    frames couples them to every frame in between, so the band is not the patch lifetime's: on 2000 slow frames of
    7-Scenes, 35 % of the system is not zero.)"""
    import scipy.linalg
    import scipy.sparse.linalg as spla
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    n = S.shape[0]
    S = S.tocsr()
    order = reverse_cuthill_mckee(S, symmetric_mode=True)
    coo = S[order][:, order].tocoo()
    upper = coo.row <= coo.col
    band = int((coo.col - coo.row)[upper].max(initial=0))
    try:
        if band <= BAND_FRACTION * n:
            ab = np.zeros((band + 1, n))
            ab[band + coo.row[upper] - coo.col[upper], coo.col[upper]] = coo.data[upper]
            x = np.empty(n)
            x[order] = scipy.linalg.solveh_banded(ab, y[order], check_finite=False)
            return x
        return spla.splu(S.tocsc()).solve(y)
    except (np.linalg.LinAlgError, RuntimeError):  # not positive definite, singular: a degenerate graph
        return spla.lsqr(S, y)[0]


def _schur_blocks(scaled: np.ndarray, lay: SparseLayout, use_kernels: bool) -> np.ndarray:
    """(NB, 6, 6): coupling Q coupling^T in the blocks of `lay.block_key`, from `scaled` (NC, 6), the coupling
    blocks times the square root of their patch's Q."""
    kernels = load_kernels() if use_kernels else None
    if kernels is not None and hasattr(kernels, "schur_blocks"):
        order = lay.by_patch
        out = kernels.schur_blocks(torch.from_numpy(np.ascontiguousarray(scaled[order])),
                                   torch.from_numpy(lay.coupling_pose[order]), torch.from_numpy(lay.patch_start),
                                   torch.from_numpy(lay.block_key), lay.P).numpy()
        lower = lay.block_key // lay.P > lay.block_key % lay.P
        out[lower] = out[lay.mirror[lower]].transpose(0, 2, 1)
        return out
    X = _bsr(scaled[:, :, None], lay.coupling_pose, lay.coupling_depth, (6 * lay.P, lay.D))  # (6, 1) blocks
    product = (X @ X.T.tobsr(blocksize=(1, 6))).tobsr(blocksize=(6, 6))
    rows = np.repeat(np.arange(lay.P), np.diff(product.indptr))
    out = np.zeros((len(lay.block_key), 6, 6))
    np.add.at(out, np.searchsorted(lay.block_key, rows * lay.P + product.indices), product.data)
    return out


def sparse_gauss_newton_step(problem: BAProblem, cam_from_world: torch.Tensor, inv_depth: torch.Tensor,
                             lm: float = 1e-4, ep: float = 1.0, huber: float = 2.0, use_kernels: bool = True,
                             layout: SparseLayout | None = None):
    """One damped Gauss-Newton step, as `gauss_newton_step` (same damping, same robust weights, same clamping of the
    depths), with sparse matrices. Returns the updated (cam_from_world, inv_depth) and the weighted cost before the
    step. `use_kernels`: the per-edge terms and the Schur complement in C++ where the kernel built, else in torch
    and scipy. `layout`: `sparse_layout(problem, F)`, computed here when not given."""
    import scipy.sparse as sp

    F = cam_from_world.shape[0]
    lay = layout if layout is not None else sparse_layout(problem, F)
    base, P, D = lay.base, lay.P, lay.D
    pair_j_from_i = cam_from_world[base.pair_j] @ inverse(cam_from_world[base.pair_i])  # (NP, 4, 4)
    AdT = adjoint(pair_j_from_i).transpose(1, 2)  # (NP, 6, 6)
    Hjj, gj, ei, ej, C_e, gd_e, cost = _edge_terms(problem, base, pair_j_from_i, AdT, inv_depth, huber, use_kernels)
    Hii, Hij, gi = pair_blocks(AdT, Hjj, gj)
    Hii, Hjj, Hij, gi, gj, ei, ej, C_e, gd_e = (t.numpy() for t in (Hii, Hjj, Hij, gi, gj, ei, ej, C_e, gd_e))
    vi, vj = base.pair_vi.numpy(), base.pair_vj.numpy()
    mi, mj, both = vi >= 0, vj >= 0, (vi >= 0) & (vj >= 0)

    vk = lay.edge_depth_var
    mk = vk >= 0
    C = np.bincount(vk[mk], C_e[mk], minlength=D)
    gd = np.bincount(vk[mk], gd_e[mk], minlength=D)
    Q = 1.0 / (C + lm * C + 1e-4)
    new_poses, new_depth = cam_from_world.clone(), inv_depth.clone()
    if P:
        terms = np.concatenate([Hii[mi], Hjj[mj], Hij[both], Hij[both].transpose(0, 2, 1)]).reshape(-1, 36)
        blocks = np.stack([np.bincount(lay.block_of_term, terms[:, a], minlength=len(lay.block_key))
                           for a in range(36)], 1).reshape(-1, 6, 6)
        g = np.zeros((P, 6))
        np.add.at(g, vi[mi], gi[mi])
        np.add.at(g, vj[mj], gj[mj])
        g = g.reshape(6 * P)
        if D:
            m_i, m_j = (lay.edge_i_var >= 0) & mk, (lay.edge_j_var >= 0) & mk
            edge_terms = np.concatenate([ei[m_i], ej[m_j]])
            coupling = np.stack([np.bincount(lay.coupling_of_term, edge_terms[:, a],
                                             minlength=len(lay.coupling_pose)) for a in range(6)], 1)  # (NC, 6)
            blocks -= _schur_blocks(coupling * np.sqrt(Q[lay.coupling_depth])[:, None], lay, use_kernels)
            Em = _bsr(coupling[:, :, None], lay.coupling_pose, lay.coupling_depth, (6 * P, D)).tocsr()
            y = g - Em @ (Q * gd)
        else:
            y = g
        S = _bsr(blocks, lay.block_key // P, lay.block_key % P, (6 * P, 6 * P))
        if 6 * P <= DENSE_SOLVE:
            dx = damped_solve(S.toarray(), y, lm, ep)
        else:
            S = S.tocsr()
            dx = _banded_damped_solve(S + sp.diags(lm * S.diagonal() + ep), y)
        new_poses[base.free_poses] = se3_exp(torch.from_numpy(dx.reshape(P, 6))) @ cam_from_world[base.free_poses]
        dd = Q * (gd - Em.T @ dx) if D else None
    else:
        dd = Q * gd
    if D:
        new_depth[base.free_depths] = (inv_depth[base.free_depths] + torch.from_numpy(dd)).clamp(1e-4, 20.0)
    return new_poses, new_depth, torch.tensor(cost, dtype=torch.float64)
