"""The `nerfvo` method's full configuration (the paper's values; `profiles.py` shrinks it on a CPU)."""

from __future__ import annotations

from nerfstudio.configs.base_config import ViewerConfig
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.plugins.types import MethodSpecification

from nerfvo_method.camera_optimizer import NerfVOCameraOptimizerConfig
from nerfvo_method.datamanager import NerfVODataManagerConfig
from nerfvo_method.model import NerfVOModelConfig
from nerfvo_method.pipeline import NerfVOPipelineConfig
from nerfvo_method.trainer import NerfVOTrainerConfig


def build_method() -> MethodSpecification:
    config = NerfVOTrainerConfig(
        method_name="nerfvo",
        steps_per_eval_batch=500,
        steps_per_eval_image=2000,
        steps_per_save=2000,
        max_num_iterations=8192,
        mixed_precision=True,
        pipeline=NerfVOPipelineConfig(
            datamanager=NerfVODataManagerConfig(),
            model=NerfVOModelConfig(
                average_init_density=0.01,
                # One SE(3) correction per keyframe on top of the tracker's pose, pulled towards it (nerfstudio's
                # pull): the map's photometric pose signal is noisy, the tracker's is not (docs/decisions.md).
                camera_optimizer=NerfVOCameraOptimizerConfig(mode="SE3", trans_l2_penalty=1e-2, rot_l2_penalty=1e-3),
            ),
        ),
        optimizers={
            "proposal_networks": {
                "optimizer": AdamOptimizerConfig(lr=1e-2, eps=1e-15),
                "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=20000),
            },
            "fields": {
                "optimizer": AdamOptimizerConfig(lr=1e-2, eps=1e-15),
                "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=20000),
            },
            "camera_opt": {
                # NeRF-VO's 1e-4 decaying to 1e-5, after a warm-up while the map forms (docs/decisions.md).
                "optimizer": AdamOptimizerConfig(lr=1e-4, eps=1e-15),
                "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-5, max_steps=8192, warmup_steps=1000),
            },
        },
        viewer=ViewerConfig(num_rays_per_chunk=1 << 15, websocket_host="127.0.0.1"),
        vis="viewer",
    )
    return MethodSpecification(
        config=config,
        description="NeRF-VO: sparse patch visual odometry with a nerfacto map (depth and normal priors)",
    )
