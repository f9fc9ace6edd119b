"""The keyframe pose corrections: nerfstudio's camera optimizer plus a pull on the keyframes' relative poses.

nerfstudio's regulariser pulls every correction towards zero, i.e. every keyframe towards the tracker's absolute pose.
Visual odometry knows its relative poses well and its absolute ones less and less along the trajectory (drift), so
that pull also resists the corrections the map can make to a drift: moving a whole stretch of keyframes together.
The relative pull instead penalises how far the corrected pose of each keyframe, seen from its predecessor's, is from
the tracker's: a correction shared by consecutive keyframes (a rigid move of the trajectory beyond them) costs
nothing, a change between them does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Type

import torch
from jaxtyping import Float
from nerfstudio.cameras.camera_optimizers import CameraOptimizer, CameraOptimizerConfig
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
    (time) order, for the relative pull."""

    config: NerfVOCameraOptimizerConfig

    def __init__(self, config: NerfVOCameraOptimizerConfig, num_cameras: int, device, **kwargs):
        super().__init__(config, num_cameras, device, **kwargs)
        self._keyframe_poses: Optional[Tensor] = None

    @property
    def uses_keyframe_poses(self) -> bool:
        """Whether the relative pull is on (only then does it need `set_keyframe_poses`)."""
        on = self.config.relative_trans_penalty > 0 or self.config.relative_rot_penalty > 0
        return on and self.config.mode != "off"

    def set_keyframe_poses(self, camera_to_world: Float[Tensor, "K 3 4"]) -> None:
        """The first K slots' uncorrected camera-to-world (NeRF frame), consecutive slots consecutive in time."""
        self._keyframe_poses = camera_to_world.detach()

    def get_loss_dict(self, loss_dict: dict) -> None:
        super().get_loss_dict(loss_dict)
        poses = self._keyframe_poses
        if not self.uses_keyframe_poses or poses is None or len(poses) < 2:
            return
        correction = self(torch.arange(len(poses), device=self.pose_adjustment.device))  # nerfstudio's exp map
        trans, rot = relative_pose_errors(correction, poses.to(correction.device, correction.dtype))
        loss_dict["camera_opt_relative"] = (
            self.config.relative_trans_penalty * trans.norm(dim=-1).sum()
            + self.config.relative_rot_penalty * rot.norm(dim=-1).sum()
        ) / self.num_cameras
