"""The frame streams as nerfstudio dataparsers (`ns-train nerfvo nerfvo-data --data ...`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Tuple, Type

import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.dataparsers.base_dataparser import DataParser, DataParserConfig, DataparserOutputs
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.utils.rich_utils import CONSOLE

from dataparsers.detect import open_stream
from dataparsers.stream import DataError, FrameStream
from tracker.config import TrackerConfig
from nerfvo_method.conventions import opencv_to_nerfstudio
from nerfvo_method.scene_transform import SceneTransform


@dataclass
class NerfVODataParserConfig(DataParserConfig):
    """Any sequence the project reads (format detected from the folder unless given)."""

    _target: Type = field(default_factory=lambda: NerfVODataParser)
    data: Path = Path()
    """Sequence folder (or video file)."""
    format: Literal["auto", "replica", "tum", "scannet", "kitti", "7scenes", "images"] = "auto"
    """Dataset layout; 'auto' detects it from the folder's contents."""
    start: int = 0
    """First frame (position in the sequence)."""
    end: Optional[int] = None
    """One past the last frame; None for all."""
    stride: int = 1
    """Take every stride-th frame."""
    resize: Optional[Tuple[int, int]] = None
    """Resize frames to (width, height); intrinsics are scaled accordingly."""
    calibration: Optional[Path] = None
    """Calibration file (fx fy cx cy [k1 k2 p1 p2 [k3]]) for an image folder or a video; by default calib.txt
    beside the frames."""
    eval_every: int = 10
    """Every eval_every-th frame (keyframe) forms the evaluation split (a SLAM sequence has no held-out set)."""
    pose_source: Literal["tracker", "ground-truth"] = "tracker"
    """'tracker': the keyframes and poses of the project's tracker (never the dataset's ground truth);
    'ground-truth': every frame at its ground-truth pose (an oracle, for upper bounds and tests)."""
    run_dir: Optional[Path] = None
    """Where the tracking results are written (set by ns-train to the run's folder) and read back from on load."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Settings of the tracker."""

    def open(self) -> FrameStream:
        return open_stream(self.data, self.format, self.start, self.end, self.stride, self.resize, self.calibration)


@dataclass
class NerfVODataParser(DataParser):
    """Builds nerfstudio cameras for a frame stream.

    Until the tracker drives the mapping, the poses are the sequence's ground truth (said on the console)."""

    config: NerfVODataParserConfig
    _tracking: Optional[object] = None

    def _ground_truth(self, stream: FrameStream):
        if not stream.has_gt_poses:
            raise DataError(f"{stream.root}: no ground-truth poses, which --pose-source ground-truth needs")
        CONSOLE.print(f"[bold yellow]nerfvo: training on the ground-truth poses of {stream.root} (oracle mode)")
        poses = stream.gt_poses()
        valid = np.all(np.isfinite(poses.reshape(len(poses), -1)), axis=1)
        return poses, np.flatnonzero(valid), None

    def _tracked(self, stream: FrameStream):
        from nerfvo_method.tracking_run import load_tracking, track_stream

        if self._tracking is None:
            run_dir = self.config.run_dir
            if run_dir is not None and (run_dir / "keyframes.txt").is_file():
                self._tracking = load_tracking(run_dir, len(stream))
            else:
                if len(stream) < self.config.tracker.init_frames:
                    raise DataError(f"{stream.root}: {len(stream)} frames, fewer than the tracker needs "
                                    f"({self.config.tracker.init_frames})")
                run_dir = run_dir or Path(".")
                self._tracking = track_stream(stream, self.config.tracker, run_dir, CONSOLE)
                CONSOLE.print(
                    f"nerfvo: tracked {len(stream)} frames at {self._tracking.fps:.1f} fps, "
                    f"{len(self._tracking.keyframes)} keyframes; trajectory in {run_dir / 'trajectory_tracking.txt'}"
                )
        result = self._tracking
        if len(result.keyframes) < 2:
            raise DataError(f"{stream.root}: the tracker found {len(result.keyframes)} keyframes, too few to map")
        extent = float(np.median(result.keyframe_median_depth))
        return result.world_from_cam, result.keyframes, extent

    def _generate_dataparser_outputs(self, split: str = "train", **kwargs) -> DataparserOutputs:
        stream = self.config.open()
        if self.config.pose_source == "ground-truth":
            poses, indices, extent = self._ground_truth(stream)
        else:
            poses, indices, extent = self._tracked(stream)
        transform = SceneTransform.from_cameras(poses[indices], scene_extent=extent)
        if split != "train":
            indices = indices[:: self.config.eval_every]
        nerf_from_cam = opencv_to_nerfstudio(transform.poses_to_nerf(poses[indices]))
        intr = stream.intrinsics
        n = len(indices)
        cameras = Cameras(
            camera_to_worlds=torch.from_numpy(nerf_from_cam[:, :3, :4]).float(),
            fx=torch.full((n, 1), intr.fx),
            fy=torch.full((n, 1), intr.fy),
            # nerfstudio's pixel centres are at half-integers, OpenCV's at integers.
            cx=torch.full((n, 1), intr.cx + 0.5),
            cy=torch.full((n, 1), intr.cy + 0.5),
            width=torch.full((n, 1), intr.width, dtype=torch.int64),
            height=torch.full((n, 1), intr.height, dtype=torch.int64),
            camera_type=CameraType.PERSPECTIVE,
        )
        transform_3x4 = torch.from_numpy(np.concatenate([transform.rotation, transform.translation[:, None]], 1))
        return DataparserOutputs(
            image_filenames=[stream.records[i].image_path for i in indices],
            cameras=cameras,
            scene_box=SceneBox(aabb=torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])),
            dataparser_transform=transform_3x4.float(),
            dataparser_scale=transform.scale,
            metadata={"frame_stream": stream, "stream_indices": indices.tolist(), "scene_transform": transform},
        )
