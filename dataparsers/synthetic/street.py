"""A procedural street with one left turn, and a vehicle's forward path along it (`--motion forward`).

The world frame is z-up, metres, as the room's. The street is two straight canyons of building blocks, 12 m
between the façades, joined at a right angle; parked cars and poles stand along the kerbs, dashed lines mark the
road, and the sky is a plain colour (rays that hit nothing). Its length is made to fit the path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from dataparsers.synthetic.render import look_at_world_from_cam
from dataparsers.synthetic.scene import RoomScene, _box, _material_texture

STEP_METRES = 0.3
"""Distance driven a frame at speed 1, metres."""
HALF_WIDTH = 6.0
"""Half the distance between the façades, metres."""
FOV_DEGREES = 85.0
"""The street camera's horizontal field of view by default, degrees (a car's wide view)."""


@dataclass(frozen=True)
class StreetLayout:
    """Where the path runs: a straight along +x from (START, 0), a quarter circle to the left, a straight along +y."""

    step: float
    """Metres a frame."""
    straight: float
    """Length of the first straight, metres."""
    radius: float
    """Radius of the turn, metres."""
    total: float
    """Length of the whole path, metres."""

    START = 5.0

    @staticmethod
    def for_path(num_frames: int, speed: float) -> "StreetLayout":
        step = STEP_METRES * speed
        total = num_frames * step
        # The turn takes at least 20 frames, as a car's does at speed; its radius stays inside the 12 m street.
        radius = float(np.clip(20 * step / (np.pi / 2), HALF_WIDTH, 15.0))
        return StreetLayout(step, max(0.45 * total, 10.0), radius, total)

    @property
    def corner_x(self) -> float:
        """x of the second straight's centre line."""
        return self.START + self.straight + self.radius

    @property
    def end_y(self) -> float:
        """y of the street's far end (30 m beyond the path's)."""
        return self.radius + max(self.total - self.straight - np.pi / 2 * self.radius, 0.0) + 30.0

    def centre_line(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) points and (N,) headings (radians from +x) at arc lengths `s` (N,) along the path."""
        a, r = self.straight, self.radius
        phi = np.clip((s - a) / r, 0.0, np.pi / 2)
        beyond = np.maximum(s - a - np.pi / 2 * r, 0.0)
        x = self.START + np.minimum(s, a) + r * np.sin(phi)
        y = r * (1 - np.cos(phi)) + beyond
        return np.stack([x, y], 1), phi


def street_path(num_frames: int, seed: int, speed: float = 1.0, offset: float = 0.0) -> np.ndarray:
    """(N, 4, 4) world_from_cam poses of a camera 1.6 m above the road looking ahead along the street: 0.3 m a frame
    times `speed`, a slow wander across the lane and the small pitch and roll of a car's body; `offset` shifts the
    path's time by this many frames (a motion blur's sub-frames)."""
    layout = StreetLayout.for_path(num_frames, speed)
    rng = np.random.default_rng(seed + 1000)
    t = np.arange(num_frames, dtype=np.float64) + offset
    xy, heading = layout.centre_line(t * layout.step)

    def wobble(amplitude: float, low: float = 0.02, high: float = 0.2) -> np.ndarray:
        freqs = rng.uniform(low, high, 3)
        phases = rng.uniform(0, 2 * np.pi, 3)
        return amplitude * sum(np.sin(f * t + p) for f, p in zip(freqs, phases)) / 3.0

    lateral = wobble(0.6, 0.01, 0.04)
    normal = np.stack([-np.sin(heading), np.cos(heading)], 1)
    position = np.concatenate([xy + lateral[:, None] * normal, (1.6 + wobble(0.03))[:, None]], 1)
    yaw = heading + wobble(0.02)
    pitch = -0.03 + wobble(0.01)
    look = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)], 1)
    roll = wobble(0.01)
    return np.stack([look_at_world_from_cam(p, p + d, r) for p, d, r in zip(position, look, roll)])


def _blocks(rng: np.random.Generator, start: float, end: float, face: float, side: float, along_x: bool,
            materials: range) -> list[tuple[trimesh.Trimesh, int]]:
    """Buildings 8-16 m long from `start` to `end` along one façade line at `face`, extending away on `side`
    (+1 or -1), each set back 0-1 m, 6-15 m tall."""
    parts = []
    u = start
    while u < end:
        length = min(rng.uniform(8.0, 16.0), end - u)
        near = face + side * rng.uniform(0.0, 1.0)
        far = near + side * 8.0
        height = rng.uniform(6.0, 15.0)
        lo_v, hi_v = min(near, far), max(near, far)
        lo, hi = ([u, lo_v, 0.0], [u + length, hi_v, height]) if along_x else ([lo_v, u, 0.0], [hi_v, u + length, height])
        parts.append((_box(lo, hi), int(rng.choice(materials))))
        u += length
    return parts


def _kerb_objects(rng: np.random.Generator, start: float, end: float, facade: float, inward: float, along_x: bool,
                  car: int, pole: int) -> list[tuple[trimesh.Trimesh, int]]:
    """Parked cars (4.2 x 1.8 x 1.5 m, 2.2 m out from the façade line at `facade`) at random gaps and poles every
    12-20 m on the pavement, along one side; `inward` (+1 or -1) points from that side to the road's centre."""
    parts = []

    def put(u0, u1, v0, v1, z1, material):
        v0, v1 = facade + inward * v0, facade + inward * v1
        lo_v, hi_v = min(v0, v1), max(v0, v1)
        lo, hi = ([u0, lo_v, 0.0], [u1, hi_v, z1]) if along_x else ([lo_v, u0, 0.0], [hi_v, u1, z1])
        parts.append((_box(lo, hi), material))

    u = start + rng.uniform(0.0, 6.0)
    while u + 4.2 < end:
        put(u, u + 4.2, 2.2, 4.0, 1.5, car)
        u += 4.2 + rng.uniform(1.0, 12.0)
    u = start + rng.uniform(0.0, 10.0)
    while u < end:
        put(u, u + 0.15, 1.0, 1.15, 4.0, pole)
        u += rng.uniform(12.0, 20.0)
    return parts


def build_street(seed: int, layout: StreetLayout) -> RoomScene:
    """The street for a seed and a path's layout: the same seed and layout give the same geometry and textures."""
    rng = np.random.default_rng(seed)
    materials = [
        ("plaster", np.array([0.32, 0.32, 0.34])),  # 0 asphalt
        ("plaster", np.array([0.95, 0.95, 0.9])),  # 1 road markings
        ("tiles", np.array([0.8, 0.7, 0.6])),  # 2-5 façades
        ("plaster", np.array([0.85, 0.85, 0.8])),
        ("wood", np.array([0.6, 0.45, 0.35])),
        ("poster", np.array([0.7, 0.5, 0.45])),
        ("fabric", np.array([0.25, 0.35, 0.55])),  # 6 cars
        ("wood", np.array([0.3, 0.3, 0.3])),  # 7 poles
    ]
    textures = np.stack([_material_texture(rng, kind, base) for kind, base in materials])
    facades = range(2, 6)
    w, cx, end_y = HALF_WIDTH, layout.corner_x, layout.end_y

    parts: list[tuple[trimesh.Trimesh, int]] = [(_box([-1.0, -w - 9.0, -0.05], [cx + w + 9.0, end_y + 1.0, 0.0]), 0)]
    parts += _blocks(rng, 0.0, cx + w, -w, -1, True, facades)  # the outer façade of the first straight
    parts += _blocks(rng, 0.0, cx - w, w, 1, True, facades)  # its inner façade
    parts += _blocks(rng, -w, end_y, cx + w, 1, False, facades)  # the outer façade of the second straight
    parts += _blocks(rng, w, end_y, cx - w, -1, False, facades)  # its inner façade
    parts.append((_box([-1.0, -w, 0.0], [0.0, w, 10.0]), int(rng.choice(facades))))  # the end behind the start
    parts.append((_box([cx - w, end_y, 0.0], [cx + w, end_y + 1.0, 10.0]), int(rng.choice(facades))))
    parts += _kerb_objects(rng, 2.0, cx - w - 2.0, -w, 1, True, 6, 7)
    parts += _kerb_objects(rng, 2.0, cx - w - 2.0, w, -1, True, 6, 7)
    parts += _kerb_objects(rng, w + 2.0, end_y - 2.0, cx + w, -1, False, 6, 7)
    parts += _kerb_objects(rng, w + 2.0, end_y - 2.0, cx - w, 1, False, 6, 7)
    for x in np.arange(1.0, cx - w, 6.0):  # dashed centre lines, 3 m of every 6 m
        parts.append((_box([x, -0.08, 0.0], [x + 3.0, 0.08, 0.005]), 1))
    for y in np.arange(w + 1.0, end_y, 6.0):
        parts.append((_box([cx - 0.08, y, 0.0], [cx + 0.08, y + 3.0, 0.005]), 1))

    mesh = trimesh.util.concatenate([m for m, _ in parts])
    face_material = np.concatenate([np.full(len(m.faces), mat, np.int32) for m, mat in parts])
    return RoomScene(
        mesh=mesh,
        face_material=face_material,
        textures=textures,
        room_min=np.array([-1.0, -w, 0.0]),
        room_max=np.array([cx + w, end_y, 15.0]),
        light_position=1e4 * np.array([0.4, -0.3, 0.85]),
        light_falloff=0.0,
        texture_metres=24.0,
        background=(0.65, 0.78, 0.92),
    )
