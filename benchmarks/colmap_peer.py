"""COLMAP (pycolmap) as the tracking peer: SIFT, sequential matching, incremental mapping with known intrinsics."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def run_colmap(stream, overlap: int = 10) -> tuple[np.ndarray, np.ndarray, float]:
    """Returns (registered mask (N,), world_from_cam (N, 4, 4), seconds). Unregistered frames are NaN."""
    import pycolmap

    intr = stream.intrinsics
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        images = tmp / "images"
        images.mkdir()
        names = []
        for i in range(len(stream)):
            name = f"{i:06d}.png"
            cv2.imwrite(str(images / name), stream.image(i)[..., ::-1])
            names.append(name)
        start = time.perf_counter()
        database = tmp / "database.db"
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = f"{intr.fx},{intr.fy},{intr.cx + 0.5},{intr.cy + 0.5}"  # COLMAP: centre at 0.5
        pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  device=pycolmap.Device.cpu)
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = overlap
        pycolmap.match_sequential(database, pairing_options=pairing, device=pycolmap.Device.cpu)
        options = pycolmap.IncrementalPipelineOptions()
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
        options.multiple_models = False
        maps = pycolmap.incremental_mapping(database, images, tmp / "sparse", options=options)
        seconds = time.perf_counter() - start
        poses = np.full((len(stream), 4, 4), np.nan)
        if maps:
            best = max(maps.values(), key=lambda m: m.num_reg_images())
            for image in best.images.values():
                if not image.has_pose:
                    continue
                cam_from_world = image.cam_from_world().matrix()
                T = np.eye(4)
                T[:3, :4] = cam_from_world
                poses[names.index(image.name)] = np.linalg.inv(T)
    registered = np.isfinite(poses.reshape(len(poses), -1)).all(1)
    return registered, poses, seconds
