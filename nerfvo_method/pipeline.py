"""NeRF-VO's pipeline: the datamanager and model; the place where tracking and dense geometry threads attach."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Type

from nerfstudio.pipelines.base_pipeline import VanillaPipeline, VanillaPipelineConfig

from nerfvo_method.datamanager import NerfVODataManagerConfig
from nerfvo_method.model import NerfVOModelConfig
from nerfvo_method.offline import allow_nerfstudio_checkpoints


@dataclass
class NerfVOPipelineConfig(VanillaPipelineConfig):
    """Datamanager and model of NeRF-VO."""

    _target: Type = field(default_factory=lambda: NerfVOPipeline)
    datamanager: NerfVODataManagerConfig = field(default_factory=NerfVODataManagerConfig)
    model: NerfVOModelConfig = field(default_factory=NerfVOModelConfig)


class NerfVOPipeline(VanillaPipeline):
    config: NerfVOPipelineConfig

    def __init__(self, config: NerfVOPipelineConfig, *args, **kwargs):
        # Every path that loads a checkpoint (resume, ns-viewer, ns-export) builds the pipeline first.
        allow_nerfstudio_checkpoints()
        super().__init__(config, *args, **kwargs)
