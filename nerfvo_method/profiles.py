"""Device profiles: the paper's configuration on CUDA, a shrunken one that trains usably on a CPU."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from nerfstudio.engine.trainer import TrainerConfig

Profile = Literal["auto", "paper", "cpu"]


def cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()


def apply_cpu_profile(config: "TrainerConfig") -> None:
    """Shrinks nerfacto for a CPU: 8 levels, 2^15 table, 16 samples, (32, 16) proposal samples, hidden width 32,
    1024 rays per batch, full precision, normals (the density gradient, second order under the normal loss) rendered
    for 256 of the rays, those with a prior normal first. With so few samples along a ray, the paper's depth-loss
    variance (1e-3, a standard deviation of 3 % of the scene) is finer than the samples' spacing and the loss never
    reaches the surface: the depth variance is 1e-2 and its weight 1e-2, and rays end at 4 scene radii (the scene is
    scaled into the unit box) rather than 1000. Measured on the demo room after 1000 iterations: the rendered depth's
    median 2.47 m against 2.38 m ground truth, 41 % of pixels off by more than 10 cm, against 5.2 m and 87 % with the
    paper's values and far plane 4, and 131 m with far plane 1000.

    A setting that differs from its config class's default (the paper's value, given on the command line) is the
    user's and is kept; the device (CPU) and full precision are not optional."""
    from nerfstudio.configs.base_config import ViewerConfig

    model_default = type(config.pipeline.model)()
    datamanager_default = type(config.pipeline.datamanager)()

    def shrink(target, reference, **values) -> None:
        for name, value in values.items():
            if getattr(target, name) == getattr(reference, name):
                setattr(target, name, value)

    shrink(config.pipeline.model, model_default, num_levels=8, log2_hashmap_size=15, max_res=1024,
           hidden_dim=32, hidden_dim_color=32, num_nerf_samples_per_ray=16, num_proposal_samples_per_ray=(32, 16),
           far_plane=4.0, depth_sigma=1e-2, depth_loss_mult=1e-2, eval_num_rays_per_chunk=4096)
    for args, reference in zip(config.pipeline.model.proposal_net_args_list,
                               model_default.proposal_net_args_list):
        if args.get("log2_hashmap_size") == reference.get("log2_hashmap_size"):
            args["log2_hashmap_size"] = min(args.get("log2_hashmap_size", 17), 15)
    if config.pipeline.model.normal_num_rays is None:
        config.pipeline.model.normal_num_rays = 256
    shrink(config.pipeline.datamanager, datamanager_default, train_num_rays_per_batch=1024,
           eval_num_rays_per_batch=1024)
    shrink(config.viewer, ViewerConfig(), num_rays_per_chunk=4096)
    config.mixed_precision = False
    config.machine.device_type = "cpu"


def resolve_profile(config: "TrainerConfig", profile: Profile) -> Literal["paper", "cpu"]:
    """Chooses the profile ('auto': the CPU profile when no GPU is present) and applies it to `config`."""
    chosen: Literal["paper", "cpu"]
    if profile == "auto":
        chosen = "paper" if (config.machine.device_type == "cuda" and cuda_available()) else "cpu"
    else:
        chosen = profile
    if chosen == "cpu":
        apply_cpu_profile(config)
    elif config.machine.device_type == "cuda" and not cuda_available():
        config.machine.device_type = "cpu"  # the paper's model, asked for by name, on a machine without a GPU
    return chosen
