"""Writes a synthetic sequence in the Replica (NICE-SLAM) layout."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from dataparsers.synthetic.render import default_camera, handheld_path, make_intersector, render_frame
from dataparsers.synthetic.scene import build_room
from dataparsers.synthetic.street import FOV_DEGREES, StreetLayout, build_street, street_path
from dataparsers.synthetic.variation import Variation, apply_texture, sensor

DEPTH_SCALE = 6553.5
"""Replica's depth PNG scale: uint16 value = metres * 6553.5."""
MAX_DEPTH = 65535 / DEPTH_SCALE
"""The farthest depth a PNG holds (10 m); farther surfaces and the sky are written as 0, unknown."""


def generate_sequence(
    out: Path, num_frames: int = 300, width: int = 320, height: int = 240, seed: int = 0, progress=None,
    supersample: int = 1, variation: Variation = Variation(),
) -> Path:
    """Renders `num_frames` frames to `out` and returns it (`supersample`: `render_frame`'s n x n rays a pixel;
    `variation`: the motion, texture and sensor, the default room's by default).

    Layout: results/frame%06d.jpg, results/depth%06d.png (uint16, scale 6553.5, 0 beyond 10 m), traj.txt (camera-to-world 4x4
    row-major per line, OpenCV axes), cam.json (width height fx fy cx cy depth_scale), mesh.ply (ground truth).
    """
    if num_frames < 1 or width < 8 or height < 8:
        raise ValueError(f"need at least one frame of 8x8 pixels, got {num_frames} frames of {width}x{height}")
    if supersample < 1:
        raise ValueError(f"supersample must be at least 1, got {supersample}")
    out = Path(out)
    results = out / "results"
    results.mkdir(parents=True, exist_ok=True)
    variation.check()
    if variation.motion == "forward":
        scene = build_street(seed, StreetLayout.for_path(num_frames, variation.speed))
        camera = default_camera(width, height, FOV_DEGREES if variation.fov is None else variation.fov)
        path = partial(street_path, num_frames, seed=seed, speed=variation.speed)
    else:
        scene = build_room(seed)
        camera = default_camera(width, height, variation.fov)
        path = partial(handheld_path, num_frames, seed=seed, speed=variation.speed,
                       rotation_only=variation.motion == "rotation")
    scene = apply_texture(scene, variation, seed)
    intersector = make_intersector(scene.mesh)
    poses = path()
    # Motion blur: renders along the motion of the half frame interval before each frame (an open shutter).
    blurred = [path(offset=-0.5 * j / (variation.blur - 1)) for j in range(1, variation.blur)]
    for i, world_from_cam in enumerate(poses):
        rgb, depth = render_frame(scene, intersector, world_from_cam, camera, supersample)
        if blurred:
            total = rgb.astype(np.float32)
            for sub in blurred:
                total += render_frame(scene, intersector, sub[i], camera, supersample)[0]
            rgb = (total / variation.blur + 0.5).astype(np.uint8)
        rgb = sensor(rgb, i, num_frames, variation, seed)
        cv2.imwrite(str(results / f"frame{i:06d}.jpg"), rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        depth_png = np.where(depth <= MAX_DEPTH, depth * DEPTH_SCALE + 0.5, 0).astype(np.uint16)
        cv2.imwrite(str(results / f"depth{i:06d}.png"), depth_png)
        if progress is not None:
            progress(i + 1, num_frames)
    np.savetxt(out / "traj.txt", poses.reshape(num_frames, 16), fmt="%.10f")
    cam = {
        "width": width,
        "height": height,
        "fx": camera.fx,
        "fy": camera.fy,
        "cx": camera.cx,
        "cy": camera.cy,
        "depth_scale": DEPTH_SCALE,
    }
    (out / "cam.json").write_text(json.dumps(cam, indent=2) + "\n")
    scene.mesh.export(out / "mesh.ply")
    return out
