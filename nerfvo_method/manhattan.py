"""The world turned to the scene's dominant planes (a Manhattan frame): the floor level under +z, the walls facing the
x and y axes, so that the viewer, meshes and point clouds stand upright and square. The tracker's world is its first
camera's, and nerfstudio's own orientation (the cameras' mean up to +z) leans by the camera's mean pitch.

    normals (N, 3) world, unit  ->  up: the floor's normals (those within `cone_deg` of the cameras' mean up, signed
                                    and averaged); the cameras' mean up where too few normals face it
                                ->  heading: the walls' normals (within `cone_deg` of the horizontal), their
                                    azimuths phi averaged four-fold (the angle of mean(exp(4 i phi)) / 4), of the four
                                    equivalent headings the one nearest the world's x axis
                                ->  every plane at once: each normal near an axis pulled onto it, the rotation
                                    solved by Procrustes (a hand-held camera's mean up leans 10-15 degrees forward:
                                    the walls level it where little floor is seen)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Literal, Optional

import numpy as np

from nerfvo_method.scene_transform import cameras_up, rotation_between

Orientation = Literal["planes", "tracker"]
"""A world's orientation: the tracker's turned to the scene's dominant planes (`scene_planes`), or the tracker's."""
MIN_SHARE = 0.02
"""The share of the normals, at least, that must face up (or lie horizontal) for the floor (the walls) to be used."""
MIN_CLOUD_POINTS = 50
"""The patches, at least, whose cloud's normals give the frame of keyframes that have no dense priors."""
MIN_CONCENTRATION = 0.25
"""|mean(exp(4 i phi))| of the walls' azimuths, at least, for them to set the heading (random azimuths: about 0)."""


@dataclass(frozen=True)
class ManhattanFrame:
    """The rotation aligned_from_world (rows: the new x, y, z axes in the world) and what it was found from."""

    rotation: np.ndarray
    """(3, 3) aligned_from_world: x_aligned = rotation @ x_world."""
    floor_share: float
    """The share of the normals that face up or down (0: the up is the cameras')."""
    wall_share: float
    """The share of the normals on vertical planes (0: none, or too scattered to set the heading: it is the world's)."""
    concentration: float
    """|mean(exp(4 i phi))| of the walls' azimuths, 0-1: 1 where every wall faces one of two perpendicular axes."""

    cameras_tilt_deg: float
    """The angle between the new up (+z) and the cameras' mean up, degrees."""

    def describe(self) -> str:
        """One line: what the frame was found from."""
        if not self.wall_share:
            up = f"the floor ({self.floor_share:.0%} of the normals)" if self.floor_share else "the cameras' mean up"
            return f"up from {up}, heading the tracker's (no walls found)"
        return (f"turned to the planes: walls {self.wall_share:.0%} of the normals (concentration "
                f"{self.concentration:.2f}), floor {self.floor_share:.0%}; up {self.cameras_tilt_deg:.1f} deg from the "
                "cameras' mean up")


def manhattan_frame(normals: np.ndarray, mean_up: np.ndarray, cone_deg: float = 20.0) -> ManhattanFrame:
    """The Manhattan frame of unit world normals (N, 3) (either sign), starting from the cameras' mean up (3,)."""
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    length = np.linalg.norm(normals, axis=1)
    ok = np.isfinite(length) & (length > 0.5)  # (a prior's missing normal is zero)
    normals = normals[ok] / length[ok, None]
    mean_up = np.asarray(mean_up, np.float64) / max(float(np.linalg.norm(mean_up)), 1e-12)
    up = mean_up
    count = max(len(normals), 1)
    near = np.cos(np.radians(cone_deg))
    floor_share = 0.0
    for _ in range(2):  # the floor found from the cameras' up, then again from the floor's own up
        dots = normals @ up
        floor = np.abs(dots) > near
        if floor.sum() < MIN_SHARE * count:
            break
        mean = (normals[floor] * np.sign(dots[floor])[:, None]).sum(0)
        up = mean / np.linalg.norm(mean)
        floor_share = float(floor.mean())
    # An orthonormal basis (e1, e2) of the horizontal plane, e1 the world's x (or y) axis laid flat.
    seed = np.eye(3)[0] if abs(up[0]) < 0.9 else np.eye(3)[1]
    e1 = seed - (seed @ up) * up
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    walls = np.abs(normals @ up) < np.sin(np.radians(cone_deg))
    wall_share, concentration, heading = 0.0, 0.0, 0.0
    if walls.sum() >= MIN_SHARE * count:
        phi = np.arctan2(normals[walls] @ e2, normals[walls] @ e1)
        mean = np.exp(4j * phi).mean()
        concentration = float(abs(mean))
        if concentration >= MIN_CONCENTRATION:
            wall_share = float(walls.mean())
            heading = float(np.angle(mean)) / 4  # in (-45, 45] degrees of e1: the nearest of the four
    if wall_share:
        x_axis = np.cos(heading) * e1 + np.sin(heading) * e2
        rotation = _refined(np.stack([x_axis, np.cross(up, x_axis), up]), normals, mean_up, near)
    else:  # the heading left as the smallest turn of the up to +z leaves it (nerfstudio's own orientation)
        rotation = rotation_between(up, np.array([0.0, 0.0, 1.0]))
    tilt = float(np.degrees(np.arccos(np.clip(rotation[2] @ mean_up, -1.0, 1.0))))
    return ManhattanFrame(rotation, floor_share, wall_share, concentration, tilt)


def _refined(rotation: np.ndarray, normals: np.ndarray, mean_up: np.ndarray, near: float,
             iterations: int = 5) -> np.ndarray:
    """The frame fitted to all planes at once: each normal within the cone of an axis is pulled onto it (signed), and
    the rotation taking the normals nearest their axes is solved (Procrustes, by SVD), a few times. The cameras' up
    counts as MIN_SHARE of the normals on +z, so that a scene of one wall direction cannot spin about it."""
    for _ in range(iterations):
        aligned = normals @ rotation.T
        axis = np.abs(aligned).argmax(1)
        value = aligned[np.arange(len(aligned)), axis]
        kept = np.abs(value) > near
        targets = np.zeros((kept.sum(), 3))
        targets[np.arange(kept.sum()), axis[kept]] = np.sign(value[kept])
        fit = targets.T @ normals[kept] + MIN_SHARE * len(normals) * np.outer([0.0, 0.0, 1.0], mean_up)
        u, _, vt = np.linalg.svd(fit)
        rotation = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return rotation


def scene_planes(keyframes: Iterable) -> ManhattanFrame:
    """The Manhattan frame of keyframes (`tracker.keyframe.Keyframe`, at their poses): from their dense priors'
    normals, else from their patches' cloud."""
    evidence = PlaneEvidence()
    for keyframe in keyframes:
        evidence.add(keyframe)
    return evidence.frame()


class PlaneEvidence:
    """What `scene_planes` reads of keyframes, gathered one keyframe at a time (so that a long run's keyframes need
    not all be held): the normals of their priors (at most `per_keyframe` confident pixels each, drawn with `seed`),
    their patches' points and their poses."""

    def __init__(self, per_keyframe: int = 4000, seed: int = 0):
        self.per_keyframe = per_keyframe
        self._rng = np.random.default_rng(seed)
        self._normals: Optional[list[np.ndarray]] = []
        """None once a keyframe without a prior came: the patches' cloud decides then."""
        self._points: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._frame: Optional[ManhattanFrame] = None
        """`frame()` of the keyframes added so far (the front end and the dataset's writing both ask for it)."""

    def add(self, keyframe) -> None:
        self._frame = None
        self._poses.append(np.asarray(keyframe.world_from_cam, np.float64))
        self._points.append(keyframe.patch_points()[0])
        if keyframe.prior is None:
            self._normals = None
        elif self._normals is not None:
            normal = keyframe.prior.normal[keyframe.prior.normal_confidence]
            if len(normal) > self.per_keyframe:
                normal = normal[self._rng.choice(len(normal), self.per_keyframe, replace=False)]
            self._normals.append(normal.astype(np.float64) @ self._poses[-1][:3, :3].T)

    def normals(self) -> Optional[np.ndarray]:
        """(N, 3) the world normals drawn from the priors; None where a keyframe had none (or none was added)."""
        return np.concatenate(self._normals) if self._normals else None

    def frame(self) -> ManhattanFrame:
        """The Manhattan frame of the keyframes added (computed once until another is added)."""
        if not self._poses:
            raise ValueError("no keyframes to find the scene's planes in")
        if self._frame is None:
            normals = self.normals()
            if normals is None:
                points = np.concatenate(self._points)
                normals = cloud_normals(points) if len(points) >= MIN_CLOUD_POINTS else np.zeros((0, 3))
            self._frame = manhattan_frame(normals, cameras_up(np.stack(self._poses)))
        return self._frame


def cloud_normals(points: np.ndarray, neighbours: int = 20) -> np.ndarray:
    """(N, 3) normals of a point cloud (N, 3), each from its `neighbours` nearest points (Open3D)."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    return np.asarray(cloud.normals)
