"""NeRF-VO's pipeline: the datamanager and model; the place where tracking and dense geometry threads attach."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Type

import numpy as np
import torch

from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackLocation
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
        from nerfvo_method.live_view import LiveView

        self.last_loss: Optional[float] = None
        self.live_view = LiveView(self)

    @property
    def streaming(self) -> bool:
        """True while (or after) this pipeline's own front end tracks the sequence."""
        return self.datamanager.frontend is not None

    def get_training_callbacks(self, training_callback_attributes) -> List[TrainingCallback]:
        callbacks = super().get_training_callbacks(training_callback_attributes)
        live = TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], self.live_view.update)
        return callbacks + [live]

    def get_train_loss_dict(self, step: int):
        # The tracker's window moves on between iterations: only keyframes that left it are refined.
        self.model.set_trainable_cameras(self.datamanager.trainable_cameras())
        self.model.set_filled_slots(self.datamanager.store.count)
        camera_optimizer = self.model.camera_optimizer
        if getattr(camera_optimizer, "uses_keyframe_poses", False):  # the relative pull compares consecutive keyframes
            camera_optimizer.set_keyframe_poses(self.datamanager.keyframe_cameras().camera_to_worlds)
        outputs, loss_dict, metrics_dict = super().get_train_loss_dict(step)
        self.last_loss = float(sum(loss.detach() for loss in loss_dict.values()))
        return outputs, loss_dict, metrics_dict

    def refined_world_from_cam(self) -> np.ndarray:
        """(K, 4, 4) the active keyframes' camera-to-world after the joint pose optimisation, in the tracker's world
        and OpenCV axes (the inverse of the dataparser's conversion), in slot order."""
        cameras = self.datamanager.keyframe_cameras()
        optimizer = self.model.camera_optimizer
        poses = []
        with torch.no_grad():
            for i in range(len(cameras)):
                camera = cameras[i : i + 1]
                camera.metadata = {"cam_idx": i}
                c2w = optimizer.apply_to_camera(camera.to(self.device)).cpu().numpy()[0]
                poses.append(np.vstack([c2w, [0, 0, 0, 1]]))
        transform = self.datamanager.scene_transform
        return transform.poses_from_nerf(nerfstudio_to_opencv(np.stack(poses)))

    def refined_every_frame(self, refined: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """(N,) timestamps and (N, 4, 4) camera-to-world in the tracker's world of every frame tracked so far: the
        refined keyframe poses (`refined_world_from_cam()` unless given), and each other frame placed on its nearest
        keyframe by its tracked relative pose (NaN where the source poses have gaps)."""
        from nerfvo_method.frontend.trajectory import place_frames

        timestamps, tracked = self.datamanager.tracked_every_frame()
        keyframes = self.datamanager.keyframe_positions()
        refined = self.refined_world_from_cam() if refined is None else refined
        inside = keyframes < len(tracked)
        return timestamps, place_frames(tracked, keyframes[inside], refined[inside])

    def write_refined_trajectory(self, run_dir: Path) -> None:
        """`trajectory_refined.txt` (TUM, every frame tracked so far) and `keyframes_refined.txt` (the keyframe
        table at the refined poses) in the run directory."""
        from nerfvo_method.frontend.keyframe_files import write_pose_table
        from tracker.trajectory_io import write_tum

        if len(self.datamanager.tracked_every_frame()[0]) == 0:
            return  # the tracker has published nothing yet
        refined = self.refined_world_from_cam()
        timestamps, placed = self.refined_every_frame(refined)
        valid = np.all(np.isfinite(placed.reshape(len(placed), -1)), axis=1)  # ground truth may have gaps
        write_tum(run_dir / "trajectory_refined.txt", timestamps[valid], placed[valid])
        store = self.datamanager.store
        k = len(refined)
        write_pose_table(run_dir / "keyframes_refined.txt", store.frame_index[:k], store.timestamps[:k], refined)
