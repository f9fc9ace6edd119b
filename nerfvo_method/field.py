"""The radiance field: nerfacto's field, with its normals computed without the hash tables' gradient."""

from __future__ import annotations

from jaxtyping import Float
from nerfstudio.fields.nerfacto_field import NerfactoField
from torch import Tensor

from nerfvo_method.hashgrid.function import positions_gradient_only


class NerfVOField(NerfactoField):
    """nerfacto's field (hash grid, density and colour MLPs, appearance embedding per keyframe slot); its hash grids are
    `CPUHashEncoding` when the model builds it (see `NerfVOModel.populate_modules`).

    `get_normals` is nerfstudio's: the negative normalised density gradient, in the NeRF's world frame, in [-1, 1]; the
    normal loss uses those, never the shaded [0, 1] output."""

    def get_normals(self) -> Float[Tensor, "*batch 3"]:
        # The gradient asked for is the positions' only: tell the C++ hash grid not to build the table's.
        with positions_gradient_only():
            return super().get_normals()
