"""A procedural indoor room: geometry (a trimesh) and solid textures with fine detail.

The world frame is z-up, metres. Every triangle carries a material index; each material is a tileable texture
image sampled by triplanar projection of the hit point, so that walls, floor and furniture all show fine,
non-repeating-looking structure for a patch tracker and for SIFT.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh

TEXTURE_SIZE = 1024
"""Texels along each side of a material's texture."""
TEXTURE_METRES = 6.0
"""World extent that one texture tile covers: no wall shows a repeat (one texel is about 6 mm)."""


@dataclass(frozen=True)
class RoomScene:
    mesh: trimesh.Trimesh
    """All surfaces in one mesh, world frame (z up), metres."""
    face_material: np.ndarray
    """(F,) int: material index of each face."""
    textures: np.ndarray
    """(num_materials, S, S, 3) float32 in [0, 1]."""
    room_min: np.ndarray
    """(3,) lower corner of the room's inner box."""
    room_max: np.ndarray
    """(3,) upper corner of the room's inner box."""
    light_position: np.ndarray
    """(3,) a point light under the ceiling."""
    light_falloff: float = 0.08
    """Light's fall-off with the squared distance, 1/m^2 (0: a sun's light, the same everywhere)."""
    texture_metres: float = TEXTURE_METRES
    """World extent that one texture tile covers, metres."""
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """RGB in [0, 1] of rays that hit nothing (the sky)."""


def _fractal_noise(rng: np.random.Generator, size: int, octaves: int = 6) -> np.ndarray:
    """Tileable multi-octave value noise in [0, 1], shape (size, size)."""
    out = np.zeros((size, size), np.float32)
    amplitude, total = 1.0, 0.0
    cells = 4
    for _ in range(octaves):
        grid = rng.random((cells, cells)).astype(np.float32)
        # Wrap-around upsampling keeps the texture tileable.
        tiled = np.tile(grid, (3, 3))
        up = cv2.resize(tiled, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)[size : 2 * size, size : 2 * size]
        out += amplitude * up
        total += amplitude
        amplitude *= 0.6
        cells *= 2
        if cells > size:
            break
    out /= total
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-6)


def _material_texture(rng: np.random.Generator, kind: str, base: np.ndarray) -> np.ndarray:
    """One material's texture (S, S, 3): a base colour modulated by noise and a pattern of the given kind."""
    s = TEXTURE_SIZE
    noise = _fractal_noise(rng, s)
    fine = _fractal_noise(rng, s, octaves=8)
    yy, xx = np.mgrid[0:s, 0:s].astype(np.float32) / s
    if kind == "tiles":
        n = 8
        lines = (np.minimum((xx * n) % 1.0, (yy * n) % 1.0) < 0.04).astype(np.float32)
        shade = 0.55 + 0.35 * noise + 0.25 * (fine - 0.5)
        shade = shade * (1.0 - 0.6 * lines)
    elif kind == "wood":
        grain = 0.5 + 0.5 * np.sin(2 * np.pi * (yy * 24 + 3.0 * noise))
        shade = 0.45 + 0.3 * grain + 0.25 * (fine - 0.5)
    elif kind == "fabric":
        weave = 0.5 + 0.25 * (np.sin(2 * np.pi * xx * 96) + np.sin(2 * np.pi * yy * 96))
        shade = 0.5 + 0.2 * weave + 0.3 * (noise - 0.5) + 0.2 * (fine - 0.5)
    elif kind == "poster":
        # Blobs of colour and speckles, like a painting or a printed poster.
        shade = 0.4 + 0.6 * noise
        colour = np.stack([_fractal_noise(rng, s, 5) for _ in range(3)], -1)
        speck = (fine > 0.7).astype(np.float32)[..., None]
        tex = 0.6 * colour + 0.4 * base * shade[..., None]
        return np.clip(tex * (1 - 0.5 * speck) + 0.5 * speck * fine[..., None], 0, 1).astype(np.float32)
    else:  # plaster
        spots = (rng.random((s, s)) < 0.002).astype(np.float32)
        spots = cv2.GaussianBlur(spots, (0, 0), 1.2) * 40
        shade = 0.55 + 0.35 * noise + 0.3 * (fine - 0.5) - np.clip(spots, 0, 0.5)
    tex = base[None, None, :] * np.clip(shade, 0, 1.2)[..., None]
    return np.clip(tex, 0, 1).astype(np.float32)


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo)
    box.apply_translation((lo + hi) / 2)
    return box


def _room_shell(lo: np.ndarray, hi: np.ndarray) -> list[trimesh.Trimesh]:
    """Six inward-facing walls as separate meshes: floor, ceiling, four walls."""
    parts = []
    t = 0.05
    parts.append(_box([lo[0], lo[1], lo[2] - t], [hi[0], hi[1], lo[2]]))  # floor
    parts.append(_box([lo[0], lo[1], hi[2]], [hi[0], hi[1], hi[2] + t]))  # ceiling
    parts.append(_box([lo[0] - t, lo[1], lo[2]], [lo[0], hi[1], hi[2]]))  # wall -x
    parts.append(_box([hi[0], lo[1], lo[2]], [hi[0] + t, hi[1], hi[2]]))  # wall +x
    parts.append(_box([lo[0], lo[1] - t, lo[2]], [hi[0], lo[1], hi[2]]))  # wall -y
    parts.append(_box([lo[0], hi[1], lo[2]], [hi[0], hi[1] + t, hi[2]]))  # wall +y
    return parts


def build_room(seed: int = 0) -> RoomScene:
    """Builds the room for a seed: the same seed gives the same geometry and textures."""
    rng = np.random.default_rng(seed)
    lo = np.array([-3.0, -2.5, 0.0])
    hi = np.array([3.0, 2.5, 2.8])

    materials: list[tuple[str, np.ndarray]] = [
        ("tiles", np.array([0.85, 0.8, 0.7])),  # 0 floor
        ("plaster", np.array([0.95, 0.95, 0.92])),  # 1 ceiling
        ("plaster", np.array([0.8, 0.85, 0.9])),  # 2 walls
        ("plaster", np.array([0.9, 0.82, 0.7])),  # 3 walls, other colour
        ("wood", np.array([0.6, 0.4, 0.25])),  # 4 furniture wood
        ("fabric", np.array([0.3, 0.45, 0.6])),  # 5 sofa
        ("poster", np.array([0.9, 0.6, 0.4])),  # 6 posters / rug
        ("wood", np.array([0.45, 0.3, 0.2])),  # 7 dark wood
    ]
    textures = np.stack([_material_texture(rng, kind, base) for kind, base in materials])

    parts: list[tuple[trimesh.Trimesh, int]] = []
    shell = _room_shell(lo, hi)
    for mesh, mat in zip(shell, [0, 1, 2, 3, 3, 2]):
        parts.append((mesh, mat))

    jitter = lambda scale: rng.uniform(-scale, scale)  # noqa: E731
    # A table with four legs near the -x wall.
    tx, ty = -1.9 + jitter(0.1), 0.4 + jitter(0.2)
    parts.append((_box([tx - 0.6, ty - 0.45, 0.72], [tx + 0.6, ty + 0.45, 0.77]), 4))
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = tx + sx * 0.52, ty + sy * 0.37
            parts.append((_box([cx - 0.03, cy - 0.03, 0.0], [cx + 0.03, cy + 0.03, 0.72]), 7))
    # A bookshelf against the +y wall with boxes ("books") on its shelves.
    bx = 0.8 + jitter(0.2)
    parts.append((_box([bx - 0.6, hi[1] - 0.35, 0.0], [bx + 0.6, hi[1] - 0.02, 1.9]), 7))
    for level in range(4):
        z0 = 0.1 + level * 0.45
        x = bx - 0.55
        while x < bx + 0.5:
            w = rng.uniform(0.03, 0.09)
            h = rng.uniform(0.2, 0.38)
            parts.append((_box([x, hi[1] - 0.6, z0], [x + w, hi[1] - 0.36, z0 + h]), int(rng.choice([5, 6, 4]))))
            x += w + rng.uniform(0.0, 0.02)
    # A sofa against the -y wall.
    sx0 = -0.2 + jitter(0.3)
    parts.append((_box([sx0 - 1.0, lo[1] + 0.02, 0.0], [sx0 + 1.0, lo[1] + 0.9, 0.45]), 5))
    parts.append((_box([sx0 - 1.0, lo[1] + 0.02, 0.45], [sx0 + 1.0, lo[1] + 0.25, 0.95]), 5))
    # A cabinet in the +x,+y corner and a cylinder stool and a sphere lamp shade.
    parts.append((_box([hi[0] - 0.6, hi[1] - 1.6, 0.0], [hi[0] - 0.02, hi[1] - 0.9, 1.1]), 4))
    stool = trimesh.creation.cylinder(radius=0.22, height=0.5, sections=32)
    stool.apply_translation([1.6 + jitter(0.2), -1.2 + jitter(0.2), 0.25])
    parts.append((stool, 6))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.25)
    ball.apply_translation([-2.4, -1.8, 1.3])
    parts.append((ball, 6))
    parts.append((_box([-2.6, -2.0, 0.0], [-2.2, -1.6, 1.05]), 7))  # the lamp's stand
    # Posters on the walls and a rug on the floor (thin boxes just off the surface).
    parts.append((_box([lo[0] + 0.0, -1.2, 1.2], [lo[0] + 0.02, -0.2, 2.0]), 6))
    parts.append((_box([hi[0] - 0.02, -0.8, 1.0], [hi[0], 0.6, 2.1]), 6))
    parts.append((_box([-1.2, hi[1] - 0.02, 1.0], [-0.3, hi[1], 2.2]), 6))
    parts.append((_box([-0.9, -0.9, 0.0], [0.9, 0.5, 0.01]), 6))

    meshes = [m for m, _ in parts]
    face_material = np.concatenate([np.full(len(m.faces), mat, np.int32) for m, mat in parts])
    mesh = trimesh.util.concatenate(meshes)
    return RoomScene(
        mesh=mesh,
        face_material=face_material,
        textures=textures,
        room_min=lo,
        room_max=hi,
        light_position=np.array([0.3, -0.2, hi[2] - 0.3]),
    )


def sample_texture(scene: RoomScene, points: np.ndarray, normals: np.ndarray, material: np.ndarray) -> np.ndarray:
    """Triplanar texture lookup. points, normals (N, 3); material (N,) -> colours (N, 3) in [0, 1]."""
    texel = TEXTURE_SIZE / scene.texture_metres
    weights = np.abs(normals) ** 4
    weights /= weights.sum(1, keepdims=True) + 1e-9
    colour = np.zeros((len(points), 3), np.float32)
    for axis in range(3):
        a, b = [(1, 2), (0, 2), (0, 1)][axis]
        u = points[:, a] * texel
        v = points[:, b] * texel
        u0, v0 = np.floor(u), np.floor(v)
        fu, fv = (u - u0)[:, None], (v - v0)[:, None]
        u0 = u0.astype(np.int64) % TEXTURE_SIZE
        v0 = v0.astype(np.int64) % TEXTURE_SIZE
        u1, v1 = (u0 + 1) % TEXTURE_SIZE, (v0 + 1) % TEXTURE_SIZE
        t = scene.textures
        c = (
            t[material, v0, u0] * (1 - fu) * (1 - fv)
            + t[material, v0, u1] * fu * (1 - fv)
            + t[material, v1, u0] * (1 - fu) * fv
            + t[material, v1, u1] * fu * fv
        )
        colour += weights[:, axis : axis + 1] * c
    return colour
