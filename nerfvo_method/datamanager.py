"""The datamanager: owns the keyframe store and serves rays from its active keyframes.

In a new run it starts the front end (tracker and dense-geometry threads) and waits for the first keyframes, from
which the scene transform is fixed; the store then grows while training goes on, and the window's pose updates move
the cameras. Replaying a finished run (ns-viewer, ns-export, nerfvo-eval) or fixed poses (the ground-truth oracle,
a trajectory file) fill the store at once."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Dict, Iterator, Optional, Tuple, Type

import numpy as np
import torch
from nerfstudio.cameras.cameras import Cameras
from nerfstudio.cameras.rays import RayBundle
from nerfstudio.data.datamanagers.base_datamanager import VanillaDataManager, VanillaDataManagerConfig
from nerfstudio.model_components.ray_generators import RayGenerator

from dataparsers.stream import DataError
from nerfvo_method.dataparser import NerfVODataParserConfig, set_scene_transform
from nerfvo_method.dense.stage import DenseStageConfig, make_dense_stage
from nerfvo_method.conventions import opencv_to_nerfstudio
from nerfvo_method.dataset import FrameStreamDataset
from nerfvo_method.frontend.keyframe_store import KeyframeStore, StoreClosed
from nerfvo_method.frontend.run_log import say
from nerfvo_method.manhattan import Orientation, scene_planes
from nerfvo_method.scene_transform import SCENE_TRANSFORM, SceneTransform
from tracker.config import TrackerConfig

PROGRESS_SECONDS = 10.0
"""While mapping waits for the tracker, how often (seconds) it says how far the tracker is."""


@dataclass
class NerfVODataManagerConfig(VanillaDataManagerConfig):
    """Rays from the keyframe store, which the tracker and the dense-geometry stage fill while training runs."""

    _target: Type = field(default_factory=lambda: NerfVODataManager)
    dataparser: NerfVODataParserConfig = field(default_factory=NerfVODataParserConfig)
    """The sequence, its frames and where the poses come from."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """The tracker's settings (as for nerfvo-track)."""
    dense: DenseStageConfig = field(default_factory=DenseStageConfig)
    """The dense prior of each keyframe."""
    train_num_rays_per_batch: int = 4096
    """Rays per training batch (the paper's 4096)."""
    eval_num_rays_per_batch: int = 4096
    """Rays per evaluation batch."""
    min_keyframes: int = 3
    """Keyframes that must have arrived before training starts (the scene is centred and scaled from them)."""
    orientation: Orientation = "planes"
    """The NeRF's world: 'planes' turned to the first keyframes' planes (floor level, walls facing the axes);
    'tracker': the tracker's, its cameras' mean up turned to +z."""
    fps: Optional[float] = None
    """Rate at which the tracker reads frames (a live camera's); None: as fast as it can."""
    seed: int = 0
    """Seed of the ray sampler."""


@dataclass
class KeyframeRayBatch:
    """How many rays `next_train` draws from the store's keyframes. It stands where nerfstudio's datamanagers keep
    their pixel sampler, because nerfstudio's point-cloud exporters (`ns-export poisson`, `pointcloud`) set the batch
    size through `datamanager.train_pixel_sampler.num_rays_per_batch`."""

    num_rays_per_batch: int


class NerfVODataManager(VanillaDataManager[FrameStreamDataset]):
    """A `VanillaDataManager` (ns-export checks for that class) whose rays come from the `KeyframeStore`."""

    config: NerfVODataManagerConfig
    store: KeyframeStore
    frontend = None
    _reported = False
    _finished_trajectory: Optional[Tuple[np.ndarray, np.ndarray]] = None

    # ---- setup ---------------------------------------------------------------------------------------------------

    def setup_train(self) -> None:
        outputs = self.train_dataparser_outputs
        meta = outputs.metadata
        stream = meta["frame_stream"]
        self.store = KeyframeStore(meta["capacity"], stream.intrinsics.height, stream.intrinsics.width)
        self._generator = torch.Generator().manual_seed(self.config.seed)
        self._version = -1
        self._nerf_rotation = torch.zeros((meta["capacity"], 3, 3))
        self._trainable = torch.zeros(meta["capacity"], dtype=torch.bool)
        self.train_ray_generator = RayGenerator(self.train_dataset.cameras.to(self.device))
        self.train_pixel_sampler = KeyframeRayBatch(self.config.train_num_rays_per_batch)
        mode = meta["mode"]
        if mode == "replay":
            for keyframe in meta["keyframes"]:
                self.store.insert(keyframe, in_window=False)
            self.store.finish()
        elif mode == "fixed-poses":
            self._fill_from_fixed_poses()
        elif self.test_mode == "val":
            self._start_frontend()
        else:
            raise DataError(f"{self.dataparser.config.run_dir}: no keyframes to load (the run never got any)")
        self._sync()

    @cached_property
    def dense_backend(self) -> str:
        """The dense prior's backend this run uses ('auto' resolved; read with every batch, resolved once)."""
        return self.config.dense.resolved(self.dataparser.config.fixed_poses).backend

    def make_dense_stage(self, stream):
        """The dense-geometry stage this configuration asks for (its backend's needs checked first)."""
        parser = self.dataparser.config
        return make_dense_stage(self.config.dense, stream, fixed_poses=parser.fixed_poses,
                                metric_poses=parser.pose_source == "ground-truth")

    def setup_eval(self) -> None:
        self.eval_ray_generator = self.train_ray_generator
        self.fixed_indices_eval_dataloader = _StoreImages(self)
        self.eval_dataloader = self.fixed_indices_eval_dataloader

    def _fill_from_fixed_poses(self) -> None:
        """Every frame with a pose (ground truth or a trajectory file) is a keyframe; the prior comes from the dense
        stage."""
        from tracker.events import KeyframeEvent

        meta = self.train_dataparser_outputs.metadata
        stream = meta["frame_stream"]
        stage = self.make_dense_stage(stream)
        poses = meta["world_from_cam"]
        intrinsics = stream.intrinsics.as_array()
        none = np.zeros((0, 2)), np.zeros(0)
        for k in meta["stream_indices"]:
            stage.add(KeyframeEvent(k, stream.timestamps[k], stream.image(k), intrinsics, poses[k], *none,
                                    window_frame_indices=np.array([k]), window_world_from_cam=poses[k][None]))
        for k in stage.ready(final=True):
            self.store.insert(replace(stage.view(k), prior=stage.prior(k)), in_window=False)
        self.store.finish()

    def _start_frontend(self) -> None:
        from nerfvo_method.frontend.relay import Frontend, median_patch_depth
        from nerfvo_method.frontend.tracking_process import check_length

        parser = self.dataparser.config
        meta = self.train_dataparser_outputs.metadata
        stream = meta["frame_stream"]
        run_dir = Path(parser.run_dir) if parser.run_dir is not None else Path(".")
        run_dir.mkdir(parents=True, exist_ok=True)
        check_length(stream, self.config.tracker)
        self.frontend = Frontend(stream, self.config.tracker, self.make_dense_stage(stream), self.store,
                                 run_dir, fps=self.config.fps)
        self.frontend.start()
        say(f"nerfvo: tracking {len(stream)} frames; training starts after {self.config.min_keyframes} "
                      "keyframes")
        try:
            self.store.wait_for(self.config.min_keyframes)
        except StoreClosed:
            self.frontend.join(5)
            raise DataError(str(self.frontend.error)) from None
        if self.store.count < self.config.min_keyframes:
            self.frontend.join(5)
            raise DataError(f"{stream.root}: the tracker found {self.store.count} keyframes, fewer than the "
                            f"{self.config.min_keyframes} mapping starts from (a static camera, or frames without "
                            "texture?)")
        poses, _, _ = self.store.poses()
        rotation = None
        if self.config.orientation == "planes":  # the first keyframes at their poses now, with their priors
            keyframes = [replace(k, world_from_cam=poses[i], prior=self.store.prior(i))
                         for i, k in enumerate(self.store.keyframes[: len(poses)])]
            frame = scene_planes(keyframes)
            rotation = frame.rotation
            say(f"nerfvo: the NeRF's world: {frame.describe()}")
        transform = SceneTransform.from_cameras(poses, scene_extent=median_patch_depth(self.store.keyframes),
                                                rotation=rotation)
        transform.save(run_dir / SCENE_TRANSFORM)
        for outputs in (self.train_dataparser_outputs, self.eval_dataset._dataparser_outputs):
            set_scene_transform(outputs, transform)
        say(f"nerfvo: {self.store.count} keyframes in; training starts (the tracker goes on)")

    # ---- the store's state as nerfstudio cameras -----------------------------------------------------------------

    @property
    def scene_transform(self) -> SceneTransform:
        return self.train_dataparser_outputs.metadata["scene_transform"]

    def _sync(self) -> None:
        """Moves the cameras of keyframes whose poses changed (and those newly inserted)."""
        poses, in_window, version = self.store.poses()
        if version == self._version:
            return
        self._version = version
        k = len(poses)
        if k == 0:
            return
        transform = self.scene_transform
        nerf = torch.from_numpy(opencv_to_nerfstudio(transform.poses_to_nerf(poses))[:, :3, :4]).float()
        for cameras in {id(c): c for c in (self.train_ray_generator.cameras, self.train_dataset.cameras)}.values():
            if len(cameras) >= k:
                cameras.camera_to_worlds[:k] = nerf.to(cameras.camera_to_worlds.device)
        self._nerf_rotation[:k] = torch.from_numpy(transform.rotation @ poses[:, :3, :3]).float()
        self._trainable[:] = False
        self._trainable[:k] = torch.from_numpy(~in_window)
        self._trainable[0] = False  # the gauge

    def trainable_cameras(self) -> torch.Tensor:
        """(capacity,) bool: keyframes whose pose the NeRF refines (active and out of the tracker's window)."""
        self._sync()
        return self._trainable.clone()

    def keyframe_cameras(self) -> Cameras:
        """The active keyframes' cameras (the tracker's poses in the NeRF's world)."""
        self._sync()
        return self.train_ray_generator.cameras[: self.store.count]

    # ---- rays ----------------------------------------------------------------------------------------------------

    def _rays(self, num_rays: int, slots: Optional[torch.Tensor] = None) -> Tuple[RayBundle, Dict]:
        if self.frontend is not None:
            self.frontend.raise_if_failed()
        self._sync()
        # Rays with a prior normal first: the model renders the density-gradient normals of the first rays only
        # (`NerfVOModelConfig.normal_num_rays`).
        sample = self.store.sample(num_rays, self._generator, slots).normals_first()
        indices = torch.stack([sample.slot, sample.y, sample.x], -1)
        batch = {"image": sample.rgb, "indices": indices}
        if self.dense_backend != "none":
            normal = (self._nerf_rotation[sample.slot] @ sample.normal_cam[..., None])[..., 0]
            batch.update(prior_depth=(sample.depth * self.scene_transform.scale)[:, None],
                         prior_depth_mask=sample.depth_mask[:, None], prior_normal=normal,
                         prior_normal_mask=sample.normal_mask[:, None])
        ray_bundle = self.train_ray_generator(indices.to(self.device))
        return ray_bundle, batch

    def next_train(self, step: int) -> Tuple[RayBundle, Dict]:
        self.train_count += 1
        return self._rays(self.train_pixel_sampler.num_rays_per_batch)

    def eval_slots(self) -> torch.Tensor:
        """Every eval_every-th active keyframe (a SLAM sequence has no held-out views)."""
        return torch.arange(0, self.store.count, self.dataparser.config.eval_every)

    def next_eval(self, step: int) -> Tuple[RayBundle, Dict]:
        self.eval_count += 1
        return self._rays(self.config.eval_num_rays_per_batch, self.eval_slots())

    def next_eval_image(self, step: int) -> Tuple[Cameras, Dict]:
        slots = self.eval_slots()
        slot = int(slots[torch.randint(len(slots), (1,), generator=self._generator)])
        return self.fixed_indices_eval_dataloader.item(slot)

    # ---- poses of every frame ------------------------------------------------------------------------------------

    def tracked_every_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(N,) timestamps and (N, 4, 4) camera-to-world (tracker's world, OpenCV axes) of every frame tracked so far
        (the fixed poses, NaN where a frame has none, when training on ground truth or a trajectory file)."""
        meta = self.train_dataparser_outputs.metadata
        stream = meta["frame_stream"]
        if meta["mode"] == "fixed-poses":
            return stream.timestamps, meta["world_from_cam"]
        if self.frontend is not None:
            trajectory = self.frontend.trajectory()
            if trajectory is None:  # nothing published yet
                return np.zeros(0), np.zeros((0, 4, 4))
            return trajectory.timestamps, trajectory.world_from_cam
        if self._finished_trajectory is None:  # a finished run's: read once
            from tracker.trajectory_io import read_tum

            self._finished_trajectory = read_tum(Path(self.dataparser.config.run_dir) / "trajectory_tracking.txt")
        return self._finished_trajectory

    def keyframe_positions(self) -> np.ndarray:
        """(K,) stream positions of the active keyframes, in slot order."""
        return self.store.frame_index[: self.store.count].copy()

    def finish(self, timeout: Optional[float] = None) -> None:
        """Waits for the front end to finish the stream (raising its error, if any), saying how far the tracker is
        every PROGRESS_SECONDS."""
        if self.frontend is not None:
            deadline = None if timeout is None else time.monotonic() + timeout
            while not self.frontend.done.is_set():
                left = PROGRESS_SECONDS if deadline is None else min(PROGRESS_SECONDS, deadline - time.monotonic())
                if left <= 0 or self.frontend.done.wait(left):
                    break
                self._say_progress()
            self.frontend.raise_if_failed()
            if self.frontend.done.is_set() and not self._reported:
                self._reported = True
                status = self.frontend.status()
                say(f"nerfvo: tracked {status.frames} frames at {status.fps:.1f} fps, {self.store.count} "
                              f"keyframes; trajectory in {self.frontend.run_dir / 'trajectory_tracking.txt'}")

    def _say_progress(self) -> None:
        status = self.frontend.status()
        if status.frames == 0 or status.fps <= 0:
            return
        left = (status.total - status.frames) / status.fps
        say(f"nerfvo: tracking, {status.frames}/{status.total} frames at {status.fps:.1f} fps, {self.store.count} "
            f"keyframes, about {left:.0f} s left")

    def shutdown(self) -> None:
        """Stops the front end's threads (Ctrl-C or an error elsewhere)."""
        if self.frontend is not None:
            self.frontend.stop()
            self.frontend.join(10)


class _StoreImages:
    """Whole keyframe images for evaluation, as nerfstudio's eval dataloaders yield them: (camera, batch)."""

    def __init__(self, datamanager: NerfVODataManager):
        self.datamanager = datamanager

    def item(self, slot: int) -> Tuple[Cameras, Dict]:
        camera = self.datamanager.keyframe_cameras()[slot : slot + 1]
        camera.metadata = {"cam_idx": slot}
        return camera, {"image": self.datamanager.store.image(slot), "image_idx": slot}

    def __len__(self) -> int:
        return len(self.datamanager.eval_slots())

    def __iter__(self) -> Iterator[Tuple[Cameras, Dict]]:
        for slot in self.datamanager.eval_slots().tolist():
            yield self.item(slot)
