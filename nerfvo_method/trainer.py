"""The trainer: chooses the device profile before the config is saved and turns data errors into one clear line."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Type

from nerfstudio.engine.trainer import Trainer, TrainerConfig
from nerfstudio.utils.rich_utils import CONSOLE

from dataparsers.stream import DataError
from nerfvo_method.profiles import Profile, resolve_profile


@dataclass
class NerfVOTrainerConfig(TrainerConfig):
    """nerfstudio's trainer configuration with a device profile."""

    _target: Type = field(default_factory=lambda: NerfVOTrainer)
    profile: Profile = "auto"
    """'paper': the paper's nerfacto (for CUDA); 'cpu': a shrunken nerfacto that trains usably on a CPU;
    'auto': 'paper' when a GPU is present, else 'cpu'."""

    def resolve(self) -> None:
        """Applies the profile once (the saved config holds the resolved one) and checks that the data opens."""
        if self.profile == "auto":
            self.profile = resolve_profile(self, "auto")
            CONSOLE.print(f"nerfvo: using the '{self.profile}' profile on {self.machine.device_type}")
        else:
            resolve_profile(self, self.profile)
        datamanager = self.pipeline.datamanager
        if datamanager.data is not None:  # the --data alias
            datamanager.dataparser.data = datamanager.data
        if datamanager.dataparser.run_dir is None:
            # Tracking results live beside config.yml, so that ns-viewer / ns-export read them back.
            datamanager.dataparser.run_dir = self.get_base_dir()
        try:
            datamanager.dataparser.open()
        except DataError as err:
            raise SystemExit(f"nerfvo: {err}") from None

    def save_config(self) -> None:
        # ns-train calls this once, after parsing the command line and before training starts.
        self.resolve()
        super().save_config()


class NerfVOTrainer(Trainer):
    config: NerfVOTrainerConfig

    def save_checkpoint(self, step: int) -> None:
        super().save_checkpoint(step)
        # The refined keyframe poses go beside the checkpoint, in the tracker's world.
        self.pipeline.write_refined_trajectory(self.base_dir / "trajectory_refined.txt")

    def setup(self, *args, **kwargs) -> None:
        try:
            super().setup(*args, **kwargs)
        except DataError as err:
            raise SystemExit(f"nerfvo: {err}") from None
