"""NeRF-VO's model: nerfacto plus the depth-KL and normal-consistency losses, trained offline-safe."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Tuple, Type
from unittest import mock

import torch
import torchmetrics.image.lpip
from nerfstudio.cameras.rays import RayBundle
from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes, TrainingCallbackLocation
from nerfstudio.field_components import mlp as nerfstudio_mlp
from nerfstudio.fields import density_fields, nerfacto_field
from nerfstudio.models import nerfacto
from nerfstudio.models.nerfacto import NerfactoModel, NerfactoModelConfig

from nerfvo_method.coarse_to_fine import LevelWeighting, alpha_at, field_hash_encoding
from nerfvo_method.contraction import FastSceneContraction
from nerfvo_method.field import NerfVOField
from nerfvo_method.fused_mlp import CPUMLP
from nerfvo_method.hashgrid.encoding import CPUHashEncoding
from nerfvo_method.losses import depth_kl_loss, normal_consistency_loss
from nerfvo_method.offline import make_lpips


@dataclass
class NerfVOModelConfig(NerfactoModelConfig):
    """nerfacto's configuration plus NeRF-VO's losses; the paper's values are the defaults (see `profiles.py` for the
    CPU profile)."""

    _target: Type = field(default_factory=lambda: NerfVOModel)
    eval_num_rays_per_chunk: int = 1 << 15
    """Rays rendered at once in evaluation and export."""
    depth_loss_mult: float = 1e-3
    """Weight of the depth-KL (DS-NeRF) loss against the aligned dense depth."""
    depth_sigma: float = 1e-3
    """Variance of the depth-KL loss's Gaussian, in NeRF units squared (the paper's 0.001)."""
    normal_loss_mult: float = 1e-5
    """Weight of the normal-consistency (MonoSDF) loss against the prior normals."""
    predict_normals: bool = True
    """Render normals from the density gradient (needed by the normal loss)."""
    orientation_loss_mult: float = 0.0
    """nerfacto's orientation loss on the density-gradient normals (nerfacto: 1e-4). Not in NeRF-VO's loss (rgb,
    depth, normal, proposal and distortion); 0 leaves it out."""
    pred_normal_loss_mult: float = 0.0
    """nerfacto's predicted-normal loss (nerfacto: 1e-3), which trains a second MLP to predict the density-gradient
    normals. Not in NeRF-VO's loss; at 0 the MLP is not run and `pred_normals` are the density-gradient normals."""
    normal_num_rays: Optional[int] = None
    """Density-gradient normals (and the normal losses) for this many rays of each training batch, those with a prior
    normal first; 0: every ray (the paper); None: the profile's (every ray on 'paper', 256 on 'cpu')."""
    coarse_to_fine_iters: Tuple[int, int] = (0, 0)
    """BARF's coarse-to-fine for the pose refinement (`coarse_to_fine.py`): the field's hash grid levels come in one
    after the other from the first training iteration to the second; (0, 0): every level from the start (nerfacto)."""
    coarse_to_fine_start_levels: float = 2.0
    """How many of the field's hash grid levels are on until the coarse-to-fine span begins."""
    cpu_hash_encoding: bool = True
    """On the CPU, run the hash grids with the C++ kernels (same parameters, outputs and gradients as nerfstudio's
    torch code, which is the fallback)."""
    cpu_fused_mlp: bool = True
    """On the CPU, render without gradients (evaluation, viewer, export) with the MLPs' layers as oneDNN GEMMs with
    bias and ReLU fused (same outputs; training uses nerfstudio's code)."""


def unshade_normals(shaded):
    """nerfstudio's NormalsShader maps unit normals n in [-1, 1] to (n + 1) / 2; this is its exact inverse."""
    return 2.0 * shaded - 1.0


class NerfVOModel(NerfactoModel):
    """nerfacto, built with `NerfVOField` and an LPIPS that never downloads, with NeRF-VO's extra losses."""

    config: NerfVOModelConfig

    def __init__(self, config: NerfVOModelConfig, scene_box, num_train_data: int, **kwargs):
        # The appearance embedding and the camera optimizer have one row per keyframe slot: the store's capacity,
        # which a replayed run (fewer cameras than slots) must match to load its checkpoint.
        metadata = kwargs.get("metadata") or {}
        super().__init__(config, scene_box, int(metadata.get("capacity", num_train_data)), **kwargs)

    def populate_modules(self):
        # nerfacto builds its field, hash grids and LPIPS by name inside populate_modules; swap in ours for that call
        # only, rather than copying the method.
        fast = self.config.cpu_hash_encoding
        encoding = CPUHashEncoding if fast else nerfstudio_mlp.HashEncoding
        contraction = FastSceneContraction if fast else nerfacto.SceneContraction
        mlp = CPUMLP if self.config.cpu_fused_mlp else nerfstudio_mlp.MLP
        with mock.patch.object(nerfacto, "NerfactoField", NerfVOField), mock.patch.object(
            torchmetrics.image.lpip, "LearnedPerceptualImagePatchSimilarity", make_lpips
        ), mock.patch.object(nerfstudio_mlp, "HashEncoding", encoding), mock.patch.object(
            density_fields, "HashEncoding", encoding
        ), mock.patch.object(nerfacto, "SceneContraction", contraction), mock.patch.object(
            nerfstudio_mlp, "MLP", mlp
        ), mock.patch.object(nerfacto_field, "MLP", mlp), mock.patch.object(density_fields, "MLP", mlp):
            super().populate_modules()
        # The normal loss trains the density through its gradient (second order), not only through the weights.
        self.field.differentiable_normals = self.config.normal_loss_mult > 0 and self.config.predict_normals
        self.field.normal_num_rays = self.config.normal_num_rays or 0
        self.field.predicted_normals_trained = self.config.pred_normal_loss_mult > 0
        losses_on_normals = (self.config.normal_loss_mult, self.config.orientation_loss_mult,
                             self.config.pred_normal_loss_mult)
        self.field.density_normals_trained = self.config.predict_normals and any(m > 0 for m in losses_on_normals)
        self.level_weighting: Optional[LevelWeighting] = None
        begin, end = self.config.coarse_to_fine_iters
        if end > begin:
            self.level_weighting = LevelWeighting(field_hash_encoding(self.field))
            self._set_coarse_to_fine(0)
        # Joint pose optimisation: one SE(3) correction per keyframe slot. Only keyframes out of the tracker's window
        # are refined (those inside take the tracker's updates) and never the first, the gauge. (nerfstudio's
        # `non_trainable_camera_indices` index the batch of requested cameras, not the cameras: with it, the first
        # ray of every batch, and any single camera asked for alone, got the identity. Instead a frozen slot's
        # correction never receives a gradient, so it stays what it was; Adam moves no row whose gradients are 0.)
        self.register_buffer("trainable_cameras", torch.ones(self.num_train_data, dtype=torch.bool), persistent=False)
        self.trainable_cameras[0] = False
        adjustment = getattr(self.camera_optimizer, "pose_adjustment", None)
        if adjustment is not None:
            adjustment.register_hook(self._mask_pose_gradient)

    def _set_coarse_to_fine(self, step: int) -> None:
        weighting = self.level_weighting
        weighting.set_alpha(alpha_at(step, self.config.coarse_to_fine_iters, weighting.num_levels,
                                     self.config.coarse_to_fine_start_levels))

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes
                               ) -> List[TrainingCallback]:
        callbacks = super().get_training_callbacks(training_callback_attributes)
        if self.level_weighting is not None:
            callbacks.append(TrainingCallback(where_to_run=[TrainingCallbackLocation.BEFORE_TRAIN_ITERATION],
                                              update_every_num_iters=1, func=self._set_coarse_to_fine))
        return callbacks

    def _mask_pose_gradient(self, grad):
        """The gradient of the pose corrections with the frozen slots' rows zeroed."""
        return grad * self.trainable_cameras[:, None].to(grad.dtype)

    def set_trainable_cameras(self, trainable: torch.Tensor) -> None:
        """(num_train_data,) bool: the slots whose pose correction trains (the first never does)."""
        self.trainable_cameras.copy_(trainable.to(self.trainable_cameras.device))
        self.trainable_cameras[0] = False

    def set_filled_slots(self, count: int) -> None:
        """The keyframe slots filled so far: a render's average appearance is theirs (`SlotEmbedding`)."""
        if self.field.embedding_appearance is not None:
            self.field.embedding_appearance.filled.fill_(count)

    def get_outputs(self, ray_bundle: RayBundle):
        outputs = super().get_outputs(ray_bundle)
        if "normals" in outputs:
            # World-frame normals from the density gradient, in [-1, 1]: the ones the normal loss compares.
            outputs["normals_world"] = unshade_normals(outputs["normals"])
        if ray_bundle.metadata is not None and "directions_norm" in ray_bundle.metadata:
            outputs["directions_norm"] = ray_bundle.metadata["directions_norm"]
        return outputs

    def get_loss_dict(self, outputs, batch, metrics_dict=None):
        loss_dict = super().get_loss_dict(outputs, batch, metrics_dict)
        if not self.training:
            return loss_dict
        rays, k = len(outputs["rgb"]), self.field.normal_num_rays  # the field renders the normals of the first k
        for name in ("orientation_loss", "pred_normal_loss"):
            if name not in loss_dict:
                continue
            if getattr(self.config, f"{name}_mult") == 0:
                del loss_dict[name]  # off (NeRF-VO's loss): not even a zero-weighted term in the backward pass
            elif 0 < k < rays:
                # nerfacto averages these over every ray; only the first k have normals (the others' terms are 0).
                loss_dict[name] = loss_dict[name] * (rays / k)
        if self.config.depth_loss_mult > 0 and "prior_depth" in batch and "directions_norm" in outputs:
            z = batch["prior_depth"].to(self.device)
            mask = batch["prior_depth_mask"].to(self.device) & (z > 0)
            distance = z * outputs["directions_norm"]  # z-depth -> distance along the ray
            # Every sampling level (the proposal networks' and the field's) in one evaluation: the samples of all
            # levels side by side, so the per-ray sum covers all levels and its mean over rays is the sum of the
            # levels' means (the same loss as one call per level, with a third of the operations).
            samples = outputs["ray_samples_list"]
            levels = len(samples)
            loss = depth_kl_loss(
                torch.cat(outputs["weights_list"], dim=-2), torch.cat([s.frustums.starts for s in samples], dim=-2),
                torch.cat([s.frustums.ends for s in samples], dim=-2), distance, mask, self.config.depth_sigma,
            )
            loss_dict["depth_loss"] = self.config.depth_loss_mult * loss / levels
        if self.config.normal_loss_mult > 0 and "prior_normal" in batch and "normals_world" in outputs:
            mask = batch["prior_normal_mask"].to(self.device)
            if 0 < k < rays:  # the other rays have no rendered normals
                mask = mask.clone()
                mask[k:] = False
            loss_dict["normal_loss"] = self.config.normal_loss_mult * normal_consistency_loss(
                outputs["normals_world"], batch["prior_normal"].to(self.device), mask
            )
        return loss_dict
