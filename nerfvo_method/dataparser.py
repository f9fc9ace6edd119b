"""The frame streams as a nerfstudio dataparser (`ns-train nerfvo --data ...`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Type

import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.dataparsers.base_dataparser import DataParser, DataParserConfig, DataparserOutputs
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.utils.rich_utils import CONSOLE

from dataparsers.selection import FrameSelection
from dataparsers.stream import DataError, FrameStream, Intrinsics
from nerfvo_method.conventions import opencv_to_nerfstudio
from nerfvo_method.frontend.keyframe_files import has_keyframes
from nerfvo_method.scene_transform import SCENE_TRANSFORM, SceneTransform


@dataclass
class NerfVODataParserConfig(FrameSelection, DataParserConfig):
    """Any sequence the project reads (format detected from the folder unless given)."""

    _target: Type = field(default_factory=lambda: NerfVODataParser)
    data: Path = Path()
    """Sequence folder (or video file)."""
    eval_every: int = 10
    """Every eval_every-th frame (keyframe) forms the evaluation split (a SLAM sequence has no held-out set)."""
    pose_source: Literal["tracker", "ground-truth", "file"] = "tracker"
    """'tracker': the tracker's keyframes and poses; 'ground-truth': every frame at its ground-truth pose (an oracle);
    'file': every frame that --poses-file has a pose for (another system's trajectory)."""
    poses_file: Optional[Path] = None
    """TUM trajectory (camera-to-world, OpenCV axes, any scale) for --pose-source file, matched to the frames by
    timestamp (within 1 ms)."""
    run_dir: Optional[Path] = None
    """Where the tracking results are written (set by ns-train to the run's folder) and read back from on load."""

    def open(self) -> FrameStream:
        """The selected frames of `data`."""
        return self.open_stream(self.data)

    @property
    def fixed_poses(self) -> bool:
        """True where the poses are given (ground truth, a file) rather than tracked."""
        return self.pose_source != "tracker"


@dataclass
class NerfVODataParser(DataParser):
    """Builds nerfstudio cameras for a frame stream. Three modes, chosen once:

    - 'stream' (the tracker's poses, a new run): one placeholder camera per frame, the capacity of the keyframe
      store; the datamanager starts the tracker and the dense stage and fills the cameras as keyframes arrive.
    - 'replay' (the tracker's poses, a run directory that holds keyframes: ns-viewer, ns-export, nerfvo-eval, a
      resumed run): the run's keyframes at their saved poses.
    - 'fixed-poses' (the ground-truth oracle, or a trajectory file): every frame with a finite pose at that pose."""

    config: NerfVODataParserConfig
    _mode: Optional[str] = None
    _replayed: Optional[tuple] = None

    def mode(self) -> str:
        if self._mode is None:
            run_dir = self.config.run_dir
            if self.config.pose_source in ("ground-truth", "file"):
                self._mode = "fixed-poses"
            elif run_dir is not None and has_keyframes(run_dir) and (run_dir / SCENE_TRANSFORM).is_file():
                self._mode = "replay"
            else:
                self._mode = "stream"
        return self._mode

    def _fixed_poses(self, stream: FrameStream):
        """(N, 4, 4) camera-to-world of every frame (NaN where there is none), the positions that have one, and the
        scene's extent in the poses' units (None where unknown)."""
        if self.config.pose_source == "file":
            return (*self._poses_from_file(stream), None)
        return self._ground_truth(stream)

    def _poses_from_file(self, stream: FrameStream) -> tuple[np.ndarray, np.ndarray]:
        """(N, 4, 4) the trajectory file's pose of each frame (NaN where it has none) and the positions that have one."""
        from dataparsers.readers.common import nearest_stamps
        from tracker.trajectory_io import read_tum

        path = self.config.poses_file
        if path is None:
            raise DataError("--pose-source file needs --pipeline.datamanager.dataparser.poses-file (a TUM trajectory)")
        if not Path(path).is_file():
            raise DataError(f"{path}: no such trajectory file")
        try:
            timestamps, world_from_cam = read_tum(Path(path))
        except ValueError as err:
            raise DataError(f"{path}: not a TUM trajectory ({err})") from None
        order = np.argsort(timestamps)
        row = nearest_stamps(timestamps[order], stream.timestamps, 1e-3)
        indices = np.flatnonzero(row >= 0)
        if len(indices) < 2:
            raise DataError(f"{path}: {len(indices)} of its poses match the timestamps of {stream.root}'s "
                            f"{len(stream)} frames (within 1 ms); at least 2 are needed")
        poses = np.full((len(stream), 4, 4), np.nan)
        poses[indices] = world_from_cam[order][row[indices]]
        CONSOLE.print(f"[bold yellow]nerfvo: training on the poses of {path} ({len(indices)} of {len(stream)} frames)")
        return poses, indices

    def _ground_truth(self, stream: FrameStream):
        if not stream.has_gt_poses:
            raise DataError(f"{stream.root}: no ground-truth poses, which --pose-source ground-truth needs")
        CONSOLE.print(f"[bold yellow]nerfvo: training on the ground-truth poses of {stream.root} (oracle mode)")
        poses = stream.gt_poses()
        valid = np.all(np.isfinite(poses.reshape(len(poses), -1)), axis=1)
        # The scene's extent (so that the surfaces, not only the cameras, sit in the unit box): the median
        # ground-truth depth of a few frames, where the dataset has depth.
        depths = [stream.gt_depth(int(i)) for i in np.flatnonzero(valid)[:: max(1, valid.sum() // 8)][:8]]
        depths = [d[d > 0] for d in depths if d is not None and (d > 0).any()]
        extent = float(np.median(np.concatenate(depths))) if depths else None
        return poses, np.flatnonzero(valid), extent

    def _replay(self, stream: FrameStream):
        """The run's keyframes and scene transform, read once (both splits use them)."""
        from nerfvo_method.frontend.keyframe_files import read_keyframes

        if self._replayed is not None:
            return self._replayed
        run_dir = self.config.run_dir
        try:
            keyframes = read_keyframes(run_dir)
            transform = SceneTransform.load(run_dir / SCENE_TRANSFORM)
        except (OSError, ValueError) as err:
            raise DataError(f"{run_dir}: cannot replay the run ({err})") from None
        if not keyframes:
            raise DataError(f"{run_dir / 'keyframes.txt'}: no keyframes")
        size = (stream.intrinsics.width, stream.intrinsics.height)
        for keyframe in keyframes:
            h, w = keyframe.image.shape[:2]
            if (w, h) != size:
                raise DataError(f"{run_dir / 'keyframes' / f'{keyframe.frame_index:06d}.png'}: a {w}x{h} keyframe, "
                                f"but the frames are read at {size[0]}x{size[1]} (the run was made with another "
                                f"--pipeline.datamanager.dataparser.resize: give the same, or a new run directory)")
        self._replayed = keyframes, transform
        return self._replayed

    def _generate_dataparser_outputs(self, split: str = "train", **kwargs) -> DataparserOutputs:
        stream = self.config.open()
        mode = self.mode()
        metadata = {"frame_stream": stream, "mode": mode, "capacity": len(stream), "keyframes": None,
                    "scene_transform": None}
        transform = None
        if mode == "fixed-poses":
            poses, indices, extent = self._fixed_poses(stream)
            transform = SceneTransform.from_cameras(poses[indices], scene_extent=extent)
            metadata.update(capacity=len(indices), world_from_cam=poses)
            picked = indices if split == "train" else indices[:: self.config.eval_every]
            nerf_from_cam = opencv_to_nerfstudio(transform.poses_to_nerf(poses[picked]))
            positions = picked.tolist()
        elif mode == "replay":
            keyframes, transform = self._replay(stream)
            metadata["keyframes"] = keyframes
            picked = keyframes if split == "train" else keyframes[:: self.config.eval_every]
            nerf_from_cam = opencv_to_nerfstudio(transform.poses_to_nerf(np.stack([k.world_from_cam for k in picked])))
            positions = [k.frame_index for k in picked]
        else:
            # One camera per frame: the store's capacity; the datamanager moves them as keyframes arrive.
            nerf_from_cam = np.tile(np.eye(4), (len(stream), 1, 1))
            positions = list(range(len(stream)))
        metadata.update(scene_transform=transform, stream_indices=positions)
        outputs = DataparserOutputs(
            image_filenames=[stream.records[i].image_path for i in positions],
            cameras=make_cameras(nerf_from_cam, stream.intrinsics),
            scene_box=SceneBox(aabb=torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])),
            metadata=metadata,
        )
        if transform is not None:
            set_scene_transform(outputs, transform)
        return outputs


def set_scene_transform(outputs: DataparserOutputs, transform: SceneTransform) -> None:
    """Records the tracker-world -> NeRF-world similarity in the outputs (nerfstudio saves it as
    dataparser_transforms.json; nerfvo's own code reads metadata['scene_transform'])."""
    outputs.metadata["scene_transform"] = transform
    outputs.dataparser_transform = torch.from_numpy(
        np.concatenate([transform.rotation, transform.translation[:, None]], 1)).float()
    outputs.dataparser_scale = transform.scale


def make_cameras(nerf_from_cam: np.ndarray, intr: Intrinsics) -> Cameras:
    """nerfstudio cameras at (N, 4, 4) camera-to-world poses already in the NeRF's world and axes."""
    n = len(nerf_from_cam)
    return Cameras(
        camera_to_worlds=torch.from_numpy(np.asarray(nerf_from_cam)[:, :3, :4]).float(),
        fx=torch.full((n, 1), intr.fx),
        fy=torch.full((n, 1), intr.fy),
        # nerfstudio's pixel centres are at half-integers, OpenCV's at integers.
        cx=torch.full((n, 1), intr.cx + 0.5),
        cy=torch.full((n, 1), intr.cy + 0.5),
        width=torch.full((n, 1), intr.width, dtype=torch.int64),
        height=torch.full((n, 1), intr.height, dtype=torch.int64),
        camera_type=CameraType.PERSPECTIVE,
    )
