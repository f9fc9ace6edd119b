"""The evaluation's pictures (matplotlib, no screen): a grid of views and the mesh from above (the trajectory's is
`tracker.trajectory_plot`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from tracker.trajectory_plot import top_view_basis


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def view_grid(path: Path, rows: Sequence[dict]):
    """Each row: rendered, gt (H, W, 3) in [0, 1], depth (H, W), normal (H, W, 3) in [0, 1] or None, title."""
    plt = _plt()
    fig, axes = plt.subplots(len(rows), 4, figsize=(12, 2.6 * len(rows)), squeeze=False)
    for row, ax in zip(rows, axes):
        ax[0].imshow(np.clip(row["rendered"], 0, 1))
        ax[1].imshow(np.clip(row["gt"], 0, 1))
        ax[2].imshow(row["depth"], cmap="turbo")
        if row.get("normal") is not None:
            ax[3].imshow(np.clip(row["normal"], 0, 1))
        for a, name in zip(ax, ["rendered", "ground truth", "depth", "normals"]):
            a.set_title(f"{row['title']}: {name}", fontsize=8)
            a.axis("off")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def mesh_top_view(path: Path, meshes: dict, up: np.ndarray, samples: int = 100_000):
    """Each named trimesh seen from above: surface samples on the ground plane, coloured by height."""
    import trimesh

    plt = _plt()
    basis = top_view_basis(up)
    up = up / np.linalg.norm(up)
    fig, axes = plt.subplots(1, len(meshes), figsize=(6 * len(meshes), 6), squeeze=False)
    for ax, (name, mesh) in zip(axes[0], meshes.items()):
        ax.set_title(name)
        ax.set_aspect("equal")
        if len(mesh.faces) == 0:
            continue
        points, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
        height = points @ up
        order = np.argsort(height)  # the highest drawn last, as seen from above
        p = points[order] @ basis.T
        ax.scatter(p[:, 0], p[:, 1], c=height[order], s=0.3, cmap="viridis")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
