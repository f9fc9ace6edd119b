"""nerfstudio dataparser registrations (entry points in pyproject.toml)."""

from __future__ import annotations

from nerfstudio.plugins.registry_dataparser import DataParserSpecification

from dataparsers.nerfstudio_dataparser import NerfVODataParserConfig

nerfvo_data = DataParserSpecification(
    config=NerfVODataParserConfig(), description="any sequence nerfvo reads; the layout is detected"
)
