"""What leaves the sliding window, kept for the bundle adjustment of the whole sequence when it ends: every weighted
correspondence (edge) and every frame's patches with their last inverse depths, of the last `global_frames` frames
(about 27 bytes an edge, some 1000 edges a frame: memory is bounded, not growing with the sequence)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ArchivedEdges:
    """Edges in the tracker's convention: (source frame's stream index, patch number, target frame's stream index,
    target uv (E, 2) in the target frame's working pixels, weight (E, 2))."""

    src: np.ndarray
    patch: np.ndarray
    dst: np.ndarray
    target: np.ndarray
    weight: np.ndarray

    def __len__(self) -> int:
        return len(self.src)


@dataclass
class MeasurementArchive:
    """The correspondences and patches of frames that have left the window (the window's own are added at the end)."""

    _edges: list[tuple[np.ndarray, ...]] = field(default_factory=list)
    patches: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """stream index -> (uv (M, 2) working pixels, inv_depth (M,)) when the frame left the window"""

    def add_edges(self, src: np.ndarray, patch: np.ndarray, dst: np.ndarray, target: np.ndarray,
                  weight: np.ndarray) -> None:
        """Keeps the edges that have weight, in compact types (float32 pixels: 1e-5 px at a 320 px frame)."""
        use = weight[:, 0] > 0
        if use.any():
            self._edges.append((src[use].astype(np.int32), patch[use].astype(np.int16), dst[use].astype(np.int32),
                                target[use].astype(np.float32), weight[use].astype(np.float32)))

    def add_patches(self, frame: int, uv: np.ndarray, inv_depth: np.ndarray) -> None:
        self.patches[frame] = (uv.astype(np.float32), inv_depth.astype(np.float64))

    def forget_before(self, frame: int) -> None:
        """Drops the patches of the frames before `frame` in the order they were archived (which is time order to
        within the window: a frame archived after a later one waits for it), and the stored edges that only dropped
        frames used (the problem leaves out an edge whose source frame has no patches)."""
        while self.patches and next(iter(self.patches)) < frame:
            del self.patches[next(iter(self.patches))]
        while self._edges and max(self._edges[0][0].max(), self._edges[0][2].max()) < frame:
            self._edges.pop(0)

    def edges(self) -> ArchivedEdges:
        """Every archived edge, as one record (float64 and int64 again)."""
        if not self._edges:
            return ArchivedEdges(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                                 np.zeros((0, 2)), np.zeros((0, 2)))
        src, patch, dst, target, weight = (np.concatenate(x) for x in zip(*self._edges))
        return ArchivedEdges(src.astype(np.int64), patch.astype(np.int64), dst.astype(np.int64),
                             target.astype(np.float64), weight.astype(np.float64))
