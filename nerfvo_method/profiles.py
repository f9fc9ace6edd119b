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
    1024 rays per batch, full precision."""
    model = config.pipeline.model
    model.num_levels = 8
    model.log2_hashmap_size = 15
    model.max_res = 1024
    model.hidden_dim = 32
    model.hidden_dim_color = 32
    model.num_nerf_samples_per_ray = 16
    model.num_proposal_samples_per_ray = (32, 16)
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
