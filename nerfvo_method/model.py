"""NeRF-VO's model: nerfacto with NeRF-VO's field, trained offline-safe."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Type
from unittest import mock

import torchmetrics.image.lpip
from nerfstudio.models import nerfacto
from nerfstudio.models.nerfacto import NerfactoModel, NerfactoModelConfig

from nerfvo_method.field import NerfVOField
from nerfvo_method.offline import make_lpips


@dataclass
class NerfVOModelConfig(NerfactoModelConfig):
    """nerfacto's configuration; the paper's values are the defaults (see `profiles.py` for the CPU profile)."""

    _target: Type = field(default_factory=lambda: NerfVOModel)


class NerfVOModel(NerfactoModel):
    """nerfacto, built with `NerfVOField` and an LPIPS that never downloads."""

    config: NerfVOModelConfig

    def populate_modules(self):
        # nerfacto builds its field and LPIPS by name inside populate_modules; swap in ours for that call only,
        # rather than copying the method.
        with mock.patch.object(nerfacto, "NerfactoField", NerfVOField), mock.patch.object(
            torchmetrics.image.lpip, "LearnedPerceptualImagePatchSimilarity", make_lpips
        ):
            super().populate_modules()
