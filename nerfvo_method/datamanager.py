"""The datamanager: serves rays from the sequence's frames (keyframes, once the tracker streams them)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Type

from nerfstudio.data.datamanagers.base_datamanager import VanillaDataManager, VanillaDataManagerConfig

from dataparsers.nerfstudio_dataparser import NerfVODataParserConfig
from nerfvo_method.dataset import FrameStreamDataset


@dataclass
class NerfVODataManagerConfig(VanillaDataManagerConfig):
    """nerfstudio's single-process ray datamanager over a frame stream."""

    _target: Type = field(default_factory=lambda: NerfVODataManager)
    dataparser: NerfVODataParserConfig = field(default_factory=NerfVODataParserConfig)


class NerfVODataManager(VanillaDataManager[FrameStreamDataset]):
    """A `VanillaDataManager` (ns-export checks for that class) whose images come from the frame stream."""

    config: NerfVODataManagerConfig
