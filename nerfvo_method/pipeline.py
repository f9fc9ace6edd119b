"""NeRF-VO's pipeline: the datamanager and model; the place where tracking and dense geometry threads attach."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Type

import numpy as np
import torch

from nerfstudio.pipelines.base_pipeline import VanillaPipeline, VanillaPipelineConfig

from nerfvo_method.conventions import nerfstudio_to_opencv
from nerfvo_method.datamanager import NerfVODataManagerConfig
from nerfvo_method.model import NerfVOModelConfig
from nerfvo_method.offline import allow_nerfstudio_checkpoints


@dataclass
class NerfVOPipelineConfig(VanillaPipelineConfig):
    """Datamanager and model of NeRF-VO."""

    _target: Type = field(default_factory=lambda: NerfVOPipeline)
    datamanager: NerfVODataManagerConfig = field(default_factory=NerfVODataManagerConfig)
    model: NerfVOModelConfig = field(default_factory=NerfVOModelConfig)


class NerfVOPipeline(VanillaPipeline):
    config: NerfVOPipelineConfig

    def __init__(self, config: NerfVOPipelineConfig, *args, **kwargs):
        # Every path that loads a checkpoint (resume, ns-viewer, ns-export) builds the pipeline first.
        allow_nerfstudio_checkpoints()
        super().__init__(config, *args, **kwargs)

    def refined_world_from_cam(self) -> np.ndarray:
        """(K, 4, 4) the keyframes' camera-to-world after the joint pose optimisation, in the tracker's world and
        OpenCV axes (the inverse of the dataparser's conversion)."""
        outputs = self.datamanager.train_dataparser_outputs
        cameras = self.datamanager.train_dataset.cameras
        optimizer = self.model.camera_optimizer
        poses = []
        with torch.no_grad():
            for i in range(len(cameras)):
                camera = cameras[i : i + 1]
                camera.metadata = {"cam_idx": i}
                c2w = optimizer.apply_to_camera(camera).cpu().numpy()[0]
                poses.append(np.vstack([c2w, [0, 0, 0, 1]]))
        transform = outputs.metadata["scene_transform"]
        return transform.poses_from_nerf(nerfstudio_to_opencv(np.stack(poses)))

    def refined_every_frame(self) -> np.ndarray:
        """(N, 4, 4) every frame's camera-to-world in the tracker's world: the refined keyframe poses, and each other
        frame placed on its nearest keyframe by its tracked relative pose (NaN where the source poses have gaps)."""
        from nerfvo_method.trajectory import place_frames

        metadata = self.datamanager.train_dataparser_outputs.metadata
        keyframes = np.asarray(metadata["stream_indices"], np.int64)
        return place_frames(np.asarray(metadata["world_from_cam"]), keyframes, self.refined_world_from_cam())

    def write_refined_trajectory(self, path: Path) -> None:
        """TUM file of `refined_every_frame` (timestamps as the dataset's)."""
        from tracker.trajectory_io import write_tum

        stream = self.datamanager.train_dataparser_outputs.metadata["frame_stream"]
        placed = self.refined_every_frame()
        valid = np.all(np.isfinite(placed.reshape(len(placed), -1)), axis=1)  # ground truth may have gaps
        write_tum(path, stream.timestamps[valid], placed[valid])
