"""Offline safety: nothing in the method may download at run time, and checkpoints must load on torch >= 2.6."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn

LOGGER = logging.getLogger(__name__)


def alexnet_weights_path() -> Path:
    """Where torchvision keeps the AlexNet weights that torchmetrics' LPIPS needs."""
    from torchvision.models import AlexNet_Weights

    name = AlexNet_Weights.IMAGENET1K_V1.url.rsplit("/", 1)[-1]
    return Path(torch.hub.get_dir()) / "checkpoints" / name


class UnavailableLPIPS(nn.Module):
    """Stands in for LPIPS when its weights are not on this machine: returns NaN (reported as unavailable)."""

    available = False

    def forward(self, *args, **kwargs) -> torch.Tensor:  # noqa: ARG002
        return torch.tensor(float("nan"))


def make_lpips(**kwargs) -> nn.Module:
    """torchmetrics' LPIPS when the AlexNet weights are present locally; otherwise `UnavailableLPIPS`."""
    path = alexnet_weights_path()
    if not path.is_file():
        LOGGER.warning("LPIPS unavailable: AlexNet weights not found at %s (nothing is downloaded)", path)
        return UnavailableLPIPS()
    from torchmetrics.image.lpip import LearnedPerceptualImagePatchSimilarity

    return LearnedPerceptualImagePatchSimilarity(**kwargs)


_SAFE_GLOBALS_REGISTERED = False


def allow_nerfstudio_checkpoints() -> None:
    """Lets `torch.load(weights_only=True)` (the default since torch 2.6) read nerfstudio's checkpoints, which hold
    numpy scalars. Registers only numpy's scalar and dtype types."""
    global _SAFE_GLOBALS_REGISTERED
    if _SAFE_GLOBALS_REGISTERED or not hasattr(torch.serialization, "add_safe_globals"):
        return
    import numpy as np

    try:
        from numpy.core.multiarray import scalar  # numpy < 2
    except ImportError:  # pragma: no cover - numpy 2
        from numpy._core.multiarray import scalar
    dtypes = [type(np.dtype(t)) for t in (np.float16, np.float32, np.float64, np.int32, np.int64, np.bool_)]
    torch.serialization.add_safe_globals([scalar, np.dtype, *dtypes])
    _SAFE_GLOBALS_REGISTERED = True
