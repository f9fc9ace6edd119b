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
                # Joint optimisation of the keyframe poses: one SE(3) correction per keyframe on top of the tracker's
                # pose, the first keyframe the gauge, with nerfstudio's pull of the corrections towards zero (1e-2 on
                # translation, 1e-3 on rotation), i.e. towards the tracker's estimate: the map's photometric pose
                # signal is noisy (a random walk of a few millimetres, and a slow bend along the trajectory that the
                # map cannot see) and the tracker's is not, so the pull fuses the two. Streamed rooms, 4000 iterations,
                # refined / tracking ATE 0.91 / 0.82 / 0.86 with it (one run each; two more of seed 1: 0.95, 0.93),
                # 1.05 (seed 1) without (README, pose refinement).
                # Against a large error (`benchmarks/pose_refinement.py`: 1 cm and 0.2 degrees per axis) it corrects
                # less (0.94 / 0.89 / 0.96 of the ATE left after 1000 iterations, 0.79 / 0.65 / 0.81 without).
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
                # NeRF-VO's 1e-4 decaying to 1e-5, after a warm-up over the first 1000 iterations: Adam moves every
                # free pose by about its learning rate per step whatever the gradient's size, and before the map has
                # formed the photometric gradient points nowhere useful, so the poses wandered off early and the pull
                # brought them back only slowly. Measured in replay (`benchmarks/replay_refinement.py`, 2000
                # iterations on a finished run's keyframes, deterministic): seed-0 room refined 0.554 cm without the
                # warm-up, 0.500 with 500 iterations of it, 0.478 with 1000 (tracking 0.516; those two warm-ups from
                # a pre-warm-up rate of 1e-9; 0.489 with nerfstudio's 1e-8, the default: a tiny change moves a replay
                # by about 0.01 cm); seed 2 0.339 -> 0.313 (0.325). Streamed, 8192 iterations, one run each: refined /
                # tracking 0.89 / 0.82 / 0.96 against 0.95 / 0.87 / 0.91 before (README, pose refinement).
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
