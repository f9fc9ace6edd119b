"""The bundle adjustment of a whole tracked sequence, when it ends: every frame that was in the window (keyframes and
the frames the keyframe rule removed) and every correspondence measured, where the window saw each frame's pose
only while it was among the newest `optimization_window` frames. Frames left out (lost, skipped, never in the
window) follow the nearest frame that was refined."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from tracker.bundle_adjustment import BAProblem, residual_norms
from tracker.global_bundle_adjustment import sparse_gauss_newton_step, sparse_layout
from tracker.lie import inverse
from tracker.measurement_archive import ArchivedEdges, MeasurementArchive
from tracker.trajectory import Trajectory

LOGGER = logging.getLogger(__name__)


@dataclass(frozen=True)
class GlobalSettings:
    iterations: int
    huber_px: float
    outlier_px: float
    """Edges whose reprojection lies farther than this from their correspondence before the first step are left
    out (0: none)."""
    pose_damping: float


@dataclass(frozen=True)
class GlobalProblem:
    frames: np.ndarray
    """(F,) the stream indices of the frames, ascending"""
    problem: BAProblem
    cam_from_world: torch.Tensor
    """(F, 4, 4) the start"""
    inv_depth: torch.Tensor
    """(F * M,) the start"""


def build_problem(trajectory: Trajectory, edges: ArchivedEdges, patches: dict[int, tuple[np.ndarray, np.ndarray]],
                  intrinsics: np.ndarray, patches_per_frame: int) -> GlobalProblem:
    """The problem over the frames that have patches, are not lost and have an edge; the first such frame of each
    of the trajectory's segments is the segment's gauge (fixed)."""
    M = patches_per_frame
    lost = trajectory.lost
    candidates = np.array(sorted(f for f in patches if not lost[f]), np.int64)
    use = np.isin(edges.src, candidates) & np.isin(edges.dst, candidates) & (edges.src != edges.dst)
    frames = np.intersect1d(candidates, np.concatenate([edges.src[use], edges.dst[use]]))
    use &= np.isin(edges.src, frames) & np.isin(edges.dst, frames)
    src, dst = np.searchsorted(frames, edges.src[use]), np.searchsorted(frames, edges.dst[use])
    F = len(frames)
    pose_free = torch.ones(F, dtype=torch.bool)
    segment = trajectory.segment[frames]
    first_of_segment = np.r_[True, segment[1:] != segment[:-1]] if F else np.zeros(0, bool)
    pose_free[torch.from_numpy(first_of_segment)] = False
    problem = BAProblem(
        intrinsics=torch.as_tensor(intrinsics, dtype=torch.float64),
        uv=torch.from_numpy(np.concatenate([patches[f][0] for f in frames]).astype(np.float64)
                            if F else np.zeros((0, 2))),
        patch_frame=torch.arange(F).repeat_interleave(M),
        edge_patch=torch.from_numpy(src * M + edges.patch[use]),
        edge_frame=torch.from_numpy(dst),
        target=torch.from_numpy(edges.target[use]),
        weight=torch.from_numpy(edges.weight[use]),
        pose_free=pose_free,
        depth_free=torch.ones(F * M, dtype=torch.bool),
    )
    return GlobalProblem(frames, problem, torch.from_numpy(np.linalg.inv(trajectory.world_from_cam[frames])),
                         torch.from_numpy(np.concatenate([patches[f][1] for f in frames]) if F else np.zeros(0)))


def gate_outliers(glob: GlobalProblem, outlier_px: float) -> GlobalProblem:
    """Without the edges whose reprojection at the start lies farther than `outlier_px` (pixels) from their target."""
    p = glob.problem
    if outlier_px <= 0 or len(p.edge_patch) == 0:
        return glob
    F = len(glob.frames)
    src = p.patch_frame[p.edge_patch]
    # One transform per pair of frames that has edges (all F * F pairs would be quadratic in the sequence).
    used, pair = torch.unique(p.edge_frame * F + src, return_inverse=True)
    j_from_i = glob.cam_from_world[used // F] @ inverse(glob.cam_from_world[used % F])
    r = residual_norms(p.uv[p.edge_patch], glob.inv_depth[p.edge_patch], p.target, pair, j_from_i, p.intrinsics)
    keep = r <= outlier_px
    return replace(glob, problem=replace(p, edge_patch=p.edge_patch[keep], edge_frame=p.edge_frame[keep],
                                         target=p.target[keep], weight=p.weight[keep]))


def follow_refined(world_from_cam: np.ndarray, refined: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(N, 4, 4) every frame's pose: the refined frames' `refined` (F, 4, 4) at stream indices `frames`, every other
    frame moved as the nearest refined frame before it (after it where none is before) moved."""
    out = world_from_cam.copy()
    if len(frames) == 0:
        return out
    out[frames] = refined
    others = np.setdiff1d(np.arange(len(out)), frames)
    nearest = np.clip(np.searchsorted(frames, others, side="right") - 1, 0, len(frames) - 1)
    ref = frames[nearest]
    correction = refined[nearest] @ np.linalg.inv(world_from_cam[ref])
    out[others] = correction @ world_from_cam[others]
    return out


def refine_globally(trajectory: Trajectory, archive: MeasurementArchive, intrinsics: np.ndarray,
                    patches_per_frame: int, settings: GlobalSettings) -> Trajectory:
    """The trajectory after `settings.iterations` Gauss-Newton steps over the whole sequence (`archive` holds every
    edge and patch, the window's included)."""
    started = time.perf_counter()
    glob = build_problem(trajectory, archive.edges(), archive.patches, intrinsics, patches_per_frame)
    if len(glob.frames) < 3 or settings.iterations <= 0:
        return trajectory
    glob = gate_outliers(glob, settings.outlier_px)
    layout = sparse_layout(glob.problem, len(glob.frames))
    poses, inv_depth, costs = glob.cam_from_world, glob.inv_depth, []
    for _ in range(settings.iterations):
        poses, inv_depth, cost = sparse_gauss_newton_step(glob.problem, poses, inv_depth, huber=settings.huber_px,
                                                          ep=settings.pose_damping, layout=layout)
        costs.append(float(cost))
    refined = np.linalg.inv(poses.numpy())
    if not (np.isfinite(refined).all() and np.isfinite(costs).all()) or costs[-1] > costs[0]:
        LOGGER.warning("the bundle adjustment of the whole sequence did not converge (cost %.4g, then %.4g); the "
                       "window's poses are kept", costs[0], costs[-1])
        return trajectory
    LOGGER.info("bundle adjustment of the whole sequence: %d frames, %d edges, %d steps, cost %.4g -> %.4g, %.1f s",
                len(glob.frames), len(glob.problem.edge_patch), settings.iterations, costs[0], costs[-1],
                time.perf_counter() - started)
    return replace(trajectory, world_from_cam=follow_refined(trajectory.world_from_cam, refined, glob.frames))
