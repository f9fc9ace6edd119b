"""One mapping training iteration as a timed function, shared by the speed benchmarks."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional


def make_step(data: Path, profile: str, rays: Optional[int] = None, cpu_hash_encoding: bool = True,
              priors: bool = False, plain: bool = False, normal_num_rays: Optional[int] = None):
    """A function running one training iteration (zero grad, loss, backward, optimiser step) of the nerfvo pipeline
    on `data`'s ground-truth poses (poses do not change an iteration's cost), returning (seconds, loss); `rays`
    defaults to the profile's. `priors`: the dataset's depth as the dense prior, so that the depth and normal losses
    run; `plain`: nerfacto's own losses only, no normals rendered. The function's `rays` attribute says how many it
    uses. `normal_num_rays`: the model's option of that name (None: the profile's)."""
    import torch
    from nerfstudio.engine.optimizers import Optimizers

    from nerfvo_method.method import build_method
    from nerfvo_method.profiles import resolve_profile

    config = build_method().config
    config.pipeline.datamanager.dataparser.data = data
    config.pipeline.datamanager.dataparser.pose_source = "ground-truth"
    resolve_profile(config, profile)
    config.machine.device_type = "cpu"
    if rays is not None:
        config.pipeline.datamanager.train_num_rays_per_batch = rays
    config.pipeline.model.cpu_hash_encoding = cpu_hash_encoding
    if priors:
        config.pipeline.datamanager.dense.backend = "ground-truth"
    if normal_num_rays is not None:
        config.pipeline.model.normal_num_rays = normal_num_rays
    if plain:
        config.pipeline.model.predict_normals = False
        config.pipeline.model.depth_loss_mult = config.pipeline.model.normal_loss_mult = 0.0
    torch.manual_seed(0)
    pipeline = config.pipeline.setup(device="cpu", test_mode="val")
    pipeline.train()
    optimizers = Optimizers(config.optimizers, pipeline.get_param_groups())
    state = {"step": 0}

    def step() -> tuple[float, float]:
        start = time.perf_counter()
        optimizers.zero_grad_all()
        torch.manual_seed(1000 + state["step"])  # the same samples for both pipelines (rays: the datamanager's seed)
        _, loss_dict, _ = pipeline.get_train_loss_dict(state["step"])
        loss = sum(loss_dict.values())
        loss.backward()
        optimizers.optimizer_step_all()
        state["step"] += 1
        return time.perf_counter() - start, float(loss)

    step.rays = config.pipeline.datamanager.train_num_rays_per_batch
    return step
