"""The radiance field: nerfacto's field, the place where the CPU hash encoding and world-frame normals plug in."""

from __future__ import annotations

from nerfstudio.fields.nerfacto_field import NerfactoField


class NerfVOField(NerfactoField):
    """nerfacto's field (hash grid, density and colour MLPs, appearance embedding per keyframe slot).

    Its `get_normals` is nerfstudio's: the negative normalised density gradient, in the NeRF's world frame, in
    [-1, 1]; the normal loss uses those, never the shaded [0, 1] output."""
