"""The CPU profile shrinks what the user left at the paper's defaults and keeps what the user set."""

from __future__ import annotations


def test_cpu_profile_keeps_the_users_settings_and_shrinks_the_rest():
    from nerfvo_method.method import build_method
    from nerfvo_method.profiles import apply_cpu_profile

    config = build_method().config
    model, datamanager = config.pipeline.model, config.pipeline.datamanager
    assert model.num_levels == 16 and datamanager.train_num_rays_per_batch == 4096 and model.normal_num_rays is None
    datamanager.train_num_rays_per_batch = 2048  # as from --pipeline.datamanager.train-num-rays-per-batch 2048
    model.depth_loss_mult = 0.0
    model.proposal_net_args_list[1]["log2_hashmap_size"] = 12
    apply_cpu_profile(config)
    assert datamanager.train_num_rays_per_batch == 2048 and model.depth_loss_mult == 0.0
    assert [args["log2_hashmap_size"] for args in model.proposal_net_args_list] == [15, 12]
    assert model.num_levels == 8 and model.num_nerf_samples_per_ray == 16 and datamanager.eval_num_rays_per_batch == 1024
    assert model.normal_num_rays == 256 and not config.mixed_precision and config.machine.device_type == "cpu"

    config = build_method().config
    config.pipeline.model.normal_num_rays = 0  # every ray, as the paper
    apply_cpu_profile(config)
    assert config.pipeline.model.normal_num_rays == 0
