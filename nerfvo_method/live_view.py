"""What nerfstudio's viewer shows of a streaming run: keyframe frustums as they arrive (moved as their poses are
refined), the tracking trajectory, the tracker's patch cloud and a small status panel.

nerfstudio draws the training cameras once, at start-up, so streamed keyframes would never appear. This uses its
extension points instead of subclassing the viewer: a `ViewerControl` (which the viewer hands its viser server) and
viewer elements for the panel, both found by the viewer on the pipeline, and a training callback for the updates."""

from __future__ import annotations

import time
from typing import Any, Optional, Protocol

import cv2
import numpy as np
import torch
from nerfstudio.viewer.viewer_elements import ViewerControl, ViewerText

from nerfvo_method.conventions import opencv_to_nerfstudio
from nerfvo_method.dense.normals import backproject_points



class ViewedPipeline(Protocol):
    """What the live view reads of the pipeline (`NerfVOPipeline` provides it)."""

    datamanager: Any
    last_loss: Optional[float]

    @property
    def streaming(self) -> bool: ...

    def refined_world_from_cam(self) -> np.ndarray: ...

VISER_SCALE = 10.0
"""nerfstudio's VISER_NERFSTUDIO_SCALE_RATIO: the viewer's scene is the NeRF's world times 10."""
KEYFRAMES = "/nerfvo/keyframes"
TRAJECTORY = "/nerfvo/trajectory"
PATCHES = "/nerfvo/patches"


class _Control(ViewerControl):
    """A ViewerControl that tells the live view when the viewer has set it up (then its server exists)."""

    def __init__(self, on_setup):
        super().__init__()
        self._on_setup = on_setup

    def _setup(self, viewer) -> None:
        super()._setup(viewer)
        self._on_setup()


class LiveView(torch.nn.Module):
    """An nn.Module only so that nerfstudio's viewer finds the control and panel elements on the pipeline (it
    looks through sub-modules); it holds no parameters."""

    def __init__(self, pipeline: ViewedPipeline, min_interval_s: float = 0.5, thumbnail_height: int = 100):
        super().__init__()
        self._pipeline = [pipeline]  # a list: not registered as a sub-module (no cycle)
        self.min_interval_s = min_interval_s
        self.thumbnail_height = thumbnail_height
        self.control = _Control(lambda: self.update(force=True))
        self.frames_tracked = ViewerText("Frames tracked", "0", disabled=True)
        self.tracking_fps = ViewerText("Tracking fps", "-", disabled=True)
        self.keyframes = ViewerText("Keyframes", "0", disabled=True)
        self.mapping_iteration = ViewerText("Mapping iteration", "-", disabled=True)
        self.loss = ViewerText("Loss", "-", disabled=True)
        self._frustums: dict[int, object] = {}
        self._patch_slots = 0
        self._points = np.zeros((0, 3), np.float32)
        self._colors = np.zeros((0, 3), np.uint8)
        self._last_update = 0.0
        self._last_version = -1
        self._last_frames = -1

    @property
    def server(self):
        return getattr(self.control, "viser_server", None)

    @property
    def frustums(self) -> dict[int, object]:
        """slot -> viser camera-frustum handle."""
        return self._frustums

    def update(self, step: Optional[int] = None, force: bool = False) -> None:
        """Brings the scene up to date (at most every `min_interval_s` unless forced); a no-op without a viewer."""
        server = self.server
        if server is None or (not force and time.monotonic() - self._last_update < self.min_interval_s):
            return
        self._last_update = time.monotonic()
        pipeline = self._pipeline[0]
        datamanager = pipeline.datamanager
        store = datamanager.store
        count = store.count
        with server.atomic():
            if count and pipeline.streaming:
                # (a finished run's or the oracle's keyframes are nerfstudio's own training cameras, drawn by it)
                self._draw_keyframes(pipeline, count)
            if count:
                self._draw_patches(datamanager, count)
            self._draw_trajectory(datamanager)
        frontend = datamanager.frontend
        if frontend is not None:
            status = frontend.status()
            self.frames_tracked.value = f"{status.frames} / {status.total}" + (" (done)" if status.done else "")
            self.tracking_fps.value = f"{status.fps:.1f}"
        else:
            self.frames_tracked.value = f"{len(datamanager.tracked_every_frame()[0])} (finished run)"
        self.keyframes.value = str(count)
        if step is not None:
            self.mapping_iteration.value = str(step)
        if pipeline.last_loss is not None:
            self.loss.value = f"{pipeline.last_loss:.4f}"

    def _draw_keyframes(self, pipeline, count: int) -> None:
        import viser.transforms as vtf

        datamanager = pipeline.datamanager
        nerf = opencv_to_nerfstudio(datamanager.scene_transform.poses_to_nerf(pipeline.refined_world_from_cam()))
        fy = datamanager.store.keyframes[0].intrinsics[1]
        h, w = datamanager.store.height, datamanager.store.width
        for slot in range(count):
            # nerfstudio's frustums look down -z; viser's down +z: turn about x by pi, as nerfstudio's viewer does
            wxyz = (vtf.SO3.from_matrix(nerf[slot, :3, :3]) @ vtf.SO3.from_x_radians(np.pi)).wxyz
            position = nerf[slot, :3, 3] * VISER_SCALE
            handle = self._frustums.get(slot)
            if handle is None:
                image = datamanager.store.images[slot].numpy()
                size = (max(1, round(w * self.thumbnail_height / h)), self.thumbnail_height)
                frame = int(datamanager.store.frame_index[slot])
                self._frustums[slot] = self.server.scene.add_camera_frustum(
                    f"{KEYFRAMES}/{frame:06d}", fov=float(2 * np.arctan(h / (2 * fy))), aspect=w / h, scale=0.1,
                    image=cv2.resize(image, size, interpolation=cv2.INTER_AREA), wxyz=wxyz, position=position,
                    color=(255, 140, 0))
            else:
                handle.wxyz, handle.position = wxyz, position

    def _draw_patches(self, datamanager, count: int) -> None:
        """The tracker's patches of each new keyframe, back-projected at their depths into the NeRF's world."""
        if count == self._patch_slots:
            return
        transform = datamanager.scene_transform
        points, colors = [self._points], [self._colors]
        for keyframe in datamanager.store.keyframes[self._patch_slots : count]:
            uv, depth = keyframe.patch_uv, keyframe.patch_depth
            keep = np.isfinite(depth) & (depth > 0) & np.isfinite(uv).all(1)
            if not keep.any():
                continue
            uv, depth = uv[keep], depth[keep]
            cam = backproject_points(uv, depth, keyframe.intrinsics)
            world = cam @ keyframe.world_from_cam[:3, :3].T + keyframe.world_from_cam[:3, 3]
            points.append(transform.points_to_nerf(world).astype(np.float32))
            h, w = keyframe.image.shape[:2]
            px = np.clip(np.round(uv).astype(int), 0, [w - 1, h - 1])
            colors.append(keyframe.image[px[:, 1], px[:, 0]])
        self._patch_slots = count
        self._points, self._colors = np.concatenate(points), np.concatenate(colors)
        if len(self._points):
            self.server.scene.add_point_cloud(PATCHES, points=self._points * VISER_SCALE, colors=self._colors,
                                              point_size=0.05)

    def _draw_trajectory(self, datamanager) -> None:
        _, tracked = datamanager.tracked_every_frame()
        unchanged = len(tracked) == self._last_frames and datamanager.store.pose_version == self._last_version
        if len(tracked) < 2 or unchanged:
            return
        self._last_frames, self._last_version = len(tracked), datamanager.store.pose_version
        finite = np.all(np.isfinite(tracked.reshape(len(tracked), -1)), axis=1)
        nerf = datamanager.scene_transform.poses_to_nerf(tracked[finite])
        self.server.scene.add_spline_catmull_rom(TRAJECTORY, positions=nerf[:, :3, 3] * VISER_SCALE, tension=0.0,
                                                 line_width=2.0, color=(40, 120, 255))
