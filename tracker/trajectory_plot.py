"""The trajectory picture: camera positions seen from above (matplotlib, no screen), with the ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np


def top_view_basis(up: np.ndarray) -> np.ndarray:
    """(2, 3) two orthonormal axes of the plane orthogonal to `up` (the ground plane)."""
    up = up / max(np.linalg.norm(up), 1e-12)
    a = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    a /= np.linalg.norm(a)
    return np.stack([a, np.cross(up, a)])


def least_extent_axis(points: np.ndarray) -> np.ndarray:
    """(3,) the world axis along which the points spread least: 'up' for a camera moving over the ground."""
    axis = np.zeros(3)
    axis[int(np.argmin(np.asarray(points).std(0)))] = 1.0
    return axis


def trajectory_top_view(path: Path, gt: Optional[np.ndarray], curves: dict[str, np.ndarray],
                        up: Optional[np.ndarray] = None, keyframes: Optional[np.ndarray] = None,
                        marked: str = "refined") -> None:
    """Draws gt (N, 3) and each named curve (N, 3) of positions, already in the ground truth's world, projected on
    the plane orthogonal to `up` (default: the axis of least extent). `keyframes` (indices) are marked on the curve
    named `marked`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reference = gt if gt is not None else next(iter(curves.values()))
    basis = top_view_basis(least_extent_axis(reference) if up is None else up)
    fig, ax = plt.subplots(figsize=(6, 6))
    if gt is not None:
        g = gt @ basis.T
        ax.plot(g[:, 0], g[:, 1], "k-", lw=2, label="ground truth")
    for (name, points), style in zip(curves.items(), ["C0-", "C3-", "C2-"]):
        p = np.asarray(points) @ basis.T
        ax.plot(p[:, 0], p[:, 1], style, lw=1, label=name)
        if keyframes is not None and name == marked:
            ax.plot(p[keyframes, 0], p[keyframes, 1], "C3.", ms=4)
    ax.set_aspect("equal")
    ax.legend()
    ax.set_title("trajectory (top view)")
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
