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
    1024 rays per batch, full precision. With so few samples along a ray, the paper's depth-loss variance (1e-3, a
    standard deviation of 3 % of the scene) is finer than the samples' spacing and the loss never reaches the
    surface: the depth variance is 1e-2 and its weight 1e-2, and rays end at 4 scene radii (the scene is scaled into
    the unit box) rather than 1000. Measured on the demo room after 1000 iterations: the rendered depth's median
    2.47 m against 2.38 m ground truth, 41 % of pixels off by more than 10 cm, against 5.2 m and 87 % with the
    paper's values and far plane 4, and 131 m with far plane 1000."""
    model = config.pipeline.model
    model.num_levels = 8
    model.log2_hashmap_size = 15
    model.max_res = 1024
    model.hidden_dim = 32
    model.hidden_dim_color = 32
    model.num_nerf_samples_per_ray = 16
    model.num_proposal_samples_per_ray = (32, 16)
    model.far_plane = 4.0
    model.depth_sigma = 1e-2
    model.depth_loss_mult = 1e-2
    model.eval_num_rays_per_chunk = 4096
    for args in model.proposal_net_args_list:
        args["log2_hashmap_size"] = min(args.get("log2_hashmap_size", 17), 15)
    datamanager = config.pipeline.datamanager
    datamanager.train_num_rays_per_batch = 1024
    datamanager.eval_num_rays_per_batch = 1024
    config.viewer.num_rays_per_chunk = 4096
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
