"""PSNR, SSIM (torchmetrics) and LPIPS (when its weights are on this machine) of a rendered view."""

from __future__ import annotations

import math

import torch
from jaxtyping import Float
from torch import Tensor

PSNR_CAP_DB = 100.0
"""PSNR of identical images is infinite; it is reported as this cap so that the JSON stays finite."""


class ImageMetrics:
    def __init__(self) -> None:
        from torchmetrics.image import PeakSignalNoiseRatio, StructuralSimilarityIndexMeasure

        from nerfvo_method.offline import make_lpips

        self._psnr = PeakSignalNoiseRatio(data_range=1.0)
        self._ssim = StructuralSimilarityIndexMeasure(data_range=1.0)
        self._lpips = make_lpips(normalize=True)

    @property
    def lpips_available(self) -> bool:
        return getattr(self._lpips, "available", True)

    @torch.no_grad()
    def __call__(self, rendered: Float[Tensor, "H W 3"], gt: Float[Tensor, "H W 3"]) -> dict:
        """Images in [0, 1]; returns psnr (dB, capped at PSNR_CAP_DB), ssim and lpips (NaN when unavailable)."""
        a = rendered.clamp(0, 1).permute(2, 0, 1)[None].float().cpu()
        b = gt.clamp(0, 1).permute(2, 0, 1)[None].float().cpu()
        psnr = float(self._psnr(a, b))
        lpips = float(self._lpips(a, b)) if self.lpips_available else math.nan
        return {"psnr": min(psnr, PSNR_CAP_DB), "ssim": float(self._ssim(a, b)), "lpips": lpips}
