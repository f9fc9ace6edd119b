"""The frame streams as nerfstudio dataparsers (`ns-train nerfvo nerfvo-data --data ...`)."""

from __future__ import annotations

import time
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
from dataparsers.stream import DataError, FrameStream, Intrinsics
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
    dense_prior: Literal["auto", "mvs", "omnidata", "sparse", "ground-truth", "none"] = "auto"
    """Dense depth/normal prior per keyframe: 'mvs' (plane-sweep stereo with the neighbouring keyframes), 'omnidata'
    (the paper's DPT-Hybrid networks; needs --omnidata-depth-checkpoint), 'sparse' (the patch depths alone),
    'ground-truth' (the dataset's depth, an oracle), 'none'; 'auto': 'mvs' with the tracker's poses, 'none' with
    ground-truth poses."""
    omnidata_depth_checkpoint: Optional[Path] = None
    """Omnidata's DPT-Hybrid depth checkpoint (omnidata_dpt_depth_v2.ckpt or omnidata_depth_dpt_hybrid.pth); never
    downloaded."""
    omnidata_normal_checkpoint: Optional[Path] = None
    """Omnidata's DPT-Hybrid normal checkpoint; without it the normals come from the aligned depth."""
    alignment: Optional[Literal["none", "min-max", "least-squares", "gaussian", "gaussian-relaxed"]] = None
    """Alignment of the dense depth to the patch depths; None: the backend's default (mvs and sparse are at the
    tracker's scale already, ground truth is scaled by least squares)."""
    mvs_neighbours: int = 4
    """Keyframes nearest in time that multi-view stereo matches against."""

    def open(self) -> FrameStream:
        return open_stream(self.data, self.format, self.start, self.end, self.stride, self.resize, self.calibration)


@dataclass(frozen=True)
class NerfPrior:
    """A keyframe's dense prior in the NeRF's frame: distances scaled, normals rotated into the NeRF's world."""

    depth: torch.Tensor
    """(H, W, 1) z-depth in NeRF units (0: none)"""
    depth_mask: torch.Tensor
    """(H, W, 1) bool"""
    normal: torch.Tensor
    """(H, W, 3) unit normals in the NeRF's world frame"""
    normal_mask: torch.Tensor
    """(H, W, 1) bool"""


@dataclass
class NerfVODataParser(DataParser):
    """Builds nerfstudio cameras for a frame stream: the tracker's keyframes at its poses (or, as an oracle, every
    frame at its ground-truth pose), with a dense depth/normal prior per keyframe."""

    config: NerfVODataParserConfig
    _tracking: Optional[object] = None
    _priors: Optional[dict] = None

    def _backend(self) -> str:
        if self.config.dense_prior != "auto":
            return self.config.dense_prior
        return "mvs" if self.config.pose_source == "tracker" else "none"

    def _dense_priors(self, stream: FrameStream, poses: np.ndarray, keyframes: np.ndarray) -> dict:
        """Dense prior of every keyframe (stream position -> DensePrior), computed once and kept in the run folder."""
        from nerfvo_method.geometry.priors import DensePrior, KeyframeView, dense_prior

        backend = self._backend()
        if self._priors is not None or backend == "none":
            return self._priors or {}
        if backend in ("mvs", "sparse", "omnidata") and self.config.pose_source != "tracker":
            raise DataError(f"{stream.root}: the '{backend}' prior needs the tracker's patches (--pose-source tracker)")
        folder = self.config.run_dir / "keyframe_priors" if self.config.run_dir is not None else None
        intr = stream.intrinsics.as_array()
        patches = self._tracking.patches if self._tracking is not None else {}
        views = {}

        def view(k: int) -> KeyframeView:
            if k not in views:
                uv, depth = patches.get(k, (np.zeros((0, 2)), np.zeros(0)))
                views[k] = KeyframeView(stream.image(k), intr, poses[k], uv, depth)
            return views[k]

        priors = {}
        start = time.perf_counter()
        for k in map(int, keyframes):
            cached = folder / f"{k:06d}.npz" if folder is not None else None
            if cached is not None and cached.is_file():
                data = np.load(cached)
                priors[k] = DensePrior(data["depth"].astype(np.float32), data["depth_confidence"],
                                       data["normal"].astype(np.float32), data["normal_confidence"])
                continue
            order = np.argsort(np.abs(keyframes - k), kind="stable")
            neighbours = [view(int(j)) for j in keyframes[order] if j != k][: self.config.mvs_neighbours]
            gt_depth = stream.gt_depth(k) if backend == "ground-truth" else None
            if backend == "ground-truth" and gt_depth is None:
                raise DataError(f"{stream.root}: no ground-truth depth for the 'ground-truth' prior")
            alignment = self.config.alignment
            if backend == "ground-truth" and self.config.pose_source == "ground-truth":
                alignment = alignment or "none"  # metric depth for metric poses
            omnidata = self._omnidata() if backend == "omnidata" else None  # loaded only if a prior is computed
            prior = dense_prior(backend, view(k), neighbours, gt_depth=gt_depth, alignment=alignment,
                                omnidata=omnidata)
            priors[k] = prior
            if cached is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(cached, depth=prior.depth.astype(np.float16), normal=prior.normal.astype(np.float16),
                                    depth_confidence=prior.depth_confidence, normal_confidence=prior.normal_confidence)
        if priors:
            coverage = np.mean([p.depth_confidence.mean() for p in priors.values()])
            CONSOLE.print(f"nerfvo: {backend} dense priors for {len(priors)} keyframes "
                          f"({coverage:.0%} of pixels confident) in {time.perf_counter() - start:.1f} s")
        self._priors = priors
        return priors

    def _omnidata(self):
        """Omnidata's networks from the configured checkpoints (cached by OmnidataPredictor), or a DataError."""
        from nerfvo_method.geometry.omnidata import OmnidataPredictor

        if self.config.omnidata_depth_checkpoint is None:
            raise DataError("the 'omnidata' prior needs --pipeline.datamanager.dataparser.omnidata-depth-checkpoint "
                            "(Omnidata's DPT-Hybrid depth weights; nothing is downloaded)")
        try:
            return OmnidataPredictor(self.config.omnidata_depth_checkpoint, self.config.omnidata_normal_checkpoint)
        except (FileNotFoundError, ValueError) as err:
            raise DataError(str(err)) from None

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

    def _tracked(self, stream: FrameStream):
        from nerfvo_method.tracking_run import load_tracking, track_for_mapping

        if self._tracking is None:
            run_dir = self.config.run_dir
            if run_dir is not None and (run_dir / "keyframes.txt").is_file():
                self._tracking = load_tracking(run_dir, len(stream))
            else:
                if len(stream) < self.config.tracker.init_frames:
                    raise DataError(f"{stream.root}: {len(stream)} frames, fewer than the tracker needs "
                                    f"({self.config.tracker.init_frames})")
                run_dir = run_dir or Path(".")
                self._tracking = track_for_mapping(stream, self.config.tracker, run_dir, CONSOLE)
                CONSOLE.print(
                    f"nerfvo: tracked {len(stream)} frames at {self._tracking.fps:.1f} fps, "
                    f"{len(self._tracking.keyframes)} keyframes; trajectory in {run_dir / 'trajectory_tracking.txt'}"
                )
        result = self._tracking
        if len(result.keyframes) < 2:
            raise DataError(f"{stream.root}: the tracker found {len(result.keyframes)} keyframes, too few to map")
        extent = float(np.median(result.keyframe_median_depth))
        return result.world_from_cam, result.keyframes, extent

    @staticmethod
    def _prior_in_nerf(prior, world_from_cam: np.ndarray, transform: SceneTransform) -> NerfPrior:
        rotation = transform.rotation @ world_from_cam[:3, :3]
        normal = prior.normal.reshape(-1, 3) @ rotation.T
        h, w = prior.depth.shape
        return NerfPrior(
            depth=torch.from_numpy(prior.depth * transform.scale).float()[..., None],
            depth_mask=torch.from_numpy(prior.depth_confidence)[..., None],
            normal=torch.from_numpy(normal.reshape(h, w, 3)).float(),
            normal_mask=torch.from_numpy(prior.normal_confidence)[..., None],
        )

    def _generate_dataparser_outputs(self, split: str = "train", **kwargs) -> DataparserOutputs:
        stream = self.config.open()
        if self.config.pose_source == "ground-truth":
            poses, indices, extent = self._ground_truth(stream)
        else:
            poses, indices, extent = self._tracked(stream)
        transform = SceneTransform.from_cameras(poses[indices], scene_extent=extent)
        priors = {}
        if split == "train":
            priors = self._dense_priors(stream, poses, indices)
        else:
            indices = indices[:: self.config.eval_every]
        nerf_from_cam = opencv_to_nerfstudio(transform.poses_to_nerf(poses[indices]))
        cameras = make_cameras(nerf_from_cam, stream.intrinsics)
        transform_3x4 = torch.from_numpy(np.concatenate([transform.rotation, transform.translation[:, None]], 1))
        return DataparserOutputs(
            image_filenames=[stream.records[i].image_path for i in indices],
            cameras=cameras,
            scene_box=SceneBox(aabb=torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])),
            dataparser_transform=transform_3x4.float(),
            dataparser_scale=transform.scale,
            metadata={
                "frame_stream": stream,
                "stream_indices": indices.tolist(),
                "scene_transform": transform,
                "world_from_cam": poses,  # every frame's pose in the source world (OpenCV axes)
                "dense_priors": [self._prior_in_nerf(priors[int(i)], poses[int(i)], transform) for i in indices]
                if priors else None,
            },
        )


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
