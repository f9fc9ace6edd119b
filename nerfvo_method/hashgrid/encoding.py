"""`CPUHashEncoding`: nerfstudio's `HashEncoding` (same parameter `hash_table`, hashing, levels and interpolation, so
checkpoints load either way) whose torch path runs the C++ kernels on the CPU."""

from __future__ import annotations

import torch
from jaxtyping import Float
from nerfstudio.field_components.encodings import HashEncoding
from torch import Tensor

from nerfvo_method.hashgrid.extension import load_extension
from nerfvo_method.hashgrid.function import HashGridFunction


class CPUHashEncoding(HashEncoding):
    """On the CPU, in float32, with the extension built: the C++ kernels; anywhere else nerfstudio's own path (tcnn on
    CUDA where installed, its torch code otherwise)."""

    use_extension: bool = True

    def pytorch_fwd(self, in_tensor: Float[Tensor, "*bs 3"]) -> Float[Tensor, "*bs output_dim"]:
        module = load_extension() if self.use_extension else None
        if (
            module is None
            or in_tensor.device.type != "cpu"
            or in_tensor.dtype != torch.float32
            or self.hash_table.dtype != torch.float32
        ):
            return super().pytorch_fwd(in_tensor)
        batch = in_tensor.shape[:-1]
        x = in_tensor.reshape(-1, 3).contiguous()
        scales = self.scalings.to(torch.float32)
        out = HashGridFunction.apply(module, x, self.hash_table, scales, self.hash_table_size)
        return out.view(*batch, self.get_out_dim())
