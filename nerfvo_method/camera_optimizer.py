"""The keyframe pose corrections: nerfstudio's camera optimizer plus a pull on the keyframes' relative poses.

nerfstudio's regulariser pulls every correction towards zero, i.e. every keyframe towards the tracker's absolute pose.
Visual odometry knows its relative poses well and its absolute ones less and less along the trajectory (drift), so
that pull also resists the corrections the map can make to a drift: moving a whole stretch of keyframes together.
The relative pull instead penalises how far the corrected pose of each keyframe, seen from its predecessor's, is from
the tracker's: a correction shared by consecutive keyframes (a rigid move of the trajectory beyond them) costs
nothing, a change between them does.

With `chained`, the parameters are increments along the keyframes rather than each keyframe's own correction: keyframe
k's correction is the rigid composition of the increments of keyframes 1..k, each a move of the trajectory from that
keyframe on about its centre. The losses are the same; only the coordinates the optimiser steps in change, so that one
step can bend or stretch the whole trajectory beyond a keyframe, the shape of visual odometry's drift.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Type

import torch
from jaxtyping import Float, Int
from nerfstudio.cameras.camera_optimizers import CameraOptimizer, CameraOptimizerConfig
from nerfstudio.cameras.lie_groups import exp_map_SE3, exp_map_SO3xR3
from torch import Tensor


@dataclass
class NerfVOCameraOptimizerConfig(CameraOptimizerConfig):
    """nerfstudio's camera optimizer (its `trans_l2_penalty` and `rot_l2_penalty` pull each correction towards zero)
    with a pull on consecutive keyframes' relative poses."""

    _target: Type = field(default_factory=lambda: NerfVOCameraOptimizer)
    relative_trans_penalty: float = 0.0
    """Weight of the pull of each pair of consecutive keyframes' relative translation (NeRF units) towards the
    tracker's, summed over the pairs and divided by the number of slots (as nerfstudio's absolute pull); 0: off."""
    relative_rot_penalty: float = 0.0
    """The same for the relative rotation (radians); 0: off."""
    chained: bool = False
    """Pose parameters as increments along the keyframes: keyframe k's correction composes the rigid moves of slots
    1..k (nerfstudio's pull acts on the composed corrections)."""


def chained_tangents(
    increments: Float[Tensor, "N 6"], centres: Float[Tensor, "N 3"]
) -> Float[Tensor, "N 6"]:
    """Each slot's correction (translation, rotation vector: nerfstudio's order) from the increments of it and every
    earlier slot, to first order in the angles: slot j's increment (dt_j, dw_j) rotates every camera k >= j by dw_j
    about camera j's centre p_j and shifts it by dt_j, so camera k gets the rotation sum_j<=k dw_j and the shift
    sum_j<=k [dt_j + dw_j x (p_k - p_j)] (its centre moves; its rotation is about its own centre, as nerfstudio
    applies a correction)."""
    d_t, d_w = increments[:, :3], increments[:, 3:]  # (N, 3) each
    w = torch.cumsum(d_w, dim=0)
    t = torch.cumsum(d_t, dim=0) + torch.cross(w, centres, dim=-1) - torch.cumsum(torch.cross(d_w, centres, dim=-1), 0)
    return torch.cat([t, w], dim=-1)


def relative_pose_errors(
    correction: Float[Tensor, "K 3 4"], camera_to_world: Float[Tensor, "K 3 4"]
) -> tuple[Float[Tensor, "K-1 3"], Float[Tensor, "K-1 3"]]:
    """Translation and rotation errors of each consecutive pair's corrected relative pose against the uncorrected one.

    A correction (R_c, t_c) moves camera k to rotation R_c R_k and centre p_k + t_c (nerfstudio applies it so). The
    pair (k-1, k): translation error R_c,k-1^T (p_k + t_c,k - p_k-1 - t_c,k-1) - (p_k - p_k-1), in the world's axes
    as the corrected camera k-1 sees them; rotation error the axis-angle of R_c,k-1^T R_c,k (small-angle vee of its
    skew part). Both are zero when the two keyframes share one correction that leaves their relative pose alone."""
    rot_c, t_c = correction[:, :, :3], correction[:, :, 3]  # (K, 3, 3), (K, 3)
    centres = camera_to_world[:, :, 3]  # (K, 3)
    step = centres[1:] - centres[:-1]  # (K-1, 3) uncorrected baseline
    moved = step + t_c[1:] - t_c[:-1]  # (K-1, 3) corrected baseline
    trans = (rot_c[:-1].transpose(1, 2) @ moved[..., None])[..., 0] - step
    between = rot_c[:-1].transpose(1, 2) @ rot_c[1:]  # (K-1, 3, 3)
    skew = 0.5 * (between - between.transpose(1, 2))
    rot = torch.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], dim=-1)
    return trans, rot


class NerfVOCameraOptimizer(CameraOptimizer):
    """nerfstudio's camera optimizer; `set_keyframe_poses` tells it the active keyframes' uncorrected poses, in slot
    (time) order, for the relative pull and the chained increments."""

    config: NerfVOCameraOptimizerConfig

    def __init__(self, config: NerfVOCameraOptimizerConfig, num_cameras: int, device, **kwargs):
        super().__init__(config, num_cameras, device, **kwargs)
        self._keyframe_poses: Optional[Tensor] = None
        if self.chained:
            # The centres the increments turn about: in the checkpoint, so that a loaded run (ns-viewer, ns-export)
            # composes the same corrections before any training step has called `set_keyframe_poses`.
            self.register_buffer("keyframe_centres", torch.zeros(num_cameras, 3, device=device))

    @property
    def chained(self) -> bool:
        """Whether the parameters are chained increments (`NerfVOCameraOptimizerConfig.chained`)."""
        return self.config.chained and self.config.mode != "off"

    @property
    def relative_pull(self) -> bool:
        """Whether the pull on consecutive keyframes' relative poses is on."""
        on = self.config.relative_trans_penalty > 0 or self.config.relative_rot_penalty > 0
        return on and self.config.mode != "off"

    @property
    def uses_keyframe_poses(self) -> bool:
        """Whether the relative pull or the chained increments are on (only then is `set_keyframe_poses` needed)."""
        return self.relative_pull or self.chained

    def set_keyframe_poses(self, camera_to_world: Float[Tensor, "K 3 4"]) -> None:
        """The first K slots' uncorrected camera-to-world (NeRF frame), consecutive slots consecutive in time."""
        self._keyframe_poses = camera_to_world.detach()
        if self.chained:
            self.keyframe_centres[: len(camera_to_world)] = camera_to_world[:, :, 3].detach().to(
                self.keyframe_centres)

    def tangents(self) -> Float[Tensor, "N 6"]:
        """Every slot's correction as a tangent vector (translation, rotation): the parameters themselves, or their
        composition along the slots when chained."""
        if self.chained:
            return chained_tangents(self.pose_adjustment, self.keyframe_centres)
        return self.pose_adjustment

    def forward(self, indices: Int[Tensor, "num_indices"]) -> Float[Tensor, "num_indices 3 4"]:
        if not self.chained:
            return super().forward(indices)
        exp_map = exp_map_SO3xR3 if self.config.mode == "SO3xR3" else exp_map_SE3
        return exp_map(self.tangents()[indices, :])

    def get_metrics_dict(self, metrics_dict: dict) -> None:
        super().get_metrics_dict(metrics_dict)
        if self.chained:  # each keyframe's correction, not the increments
            tangents = self.tangents().detach()
            trans, rot = tangents[:, :3].norm(dim=-1), tangents[:, 3:].norm(dim=-1)
            metrics_dict["camera_opt_translation_max"] = trans.max()
            metrics_dict["camera_opt_translation_mean"] = trans.mean()
            metrics_dict["camera_opt_rotation_mean"] = torch.rad2deg(rot.mean())
            metrics_dict["camera_opt_rotation_max"] = torch.rad2deg(rot.max())

    def get_loss_dict(self, loss_dict: dict) -> None:
        super().get_loss_dict(loss_dict)
        if self.chained:  # nerfstudio's pull on each keyframe's correction, not on the increments
            tangents = self.tangents()
            loss_dict["camera_opt_regularizer"] = (
                tangents[:, :3].norm(dim=-1).mean() * self.config.trans_l2_penalty
                + tangents[:, 3:].norm(dim=-1).mean() * self.config.rot_l2_penalty
            )
        poses = self._keyframe_poses
        if not self.relative_pull or poses is None or len(poses) < 2:
            return
        correction = self(torch.arange(len(poses), device=self.pose_adjustment.device))  # nerfstudio's exp map
        trans, rot = relative_pose_errors(correction, poses.to(correction.device, correction.dtype))
        loss_dict["camera_opt_relative"] = (
            self.config.relative_trans_penalty * trans.norm(dim=-1).sum()
            + self.config.relative_rot_penalty * rot.norm(dim=-1).sum()
        ) / self.num_cameras
