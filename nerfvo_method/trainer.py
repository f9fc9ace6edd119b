"""The trainer: chooses the device profile before the config is saved and turns data errors into one clear line."""

from __future__ import annotations

import json
import resource
import time
from dataclasses import dataclass, field
from typing import Optional, Type

import torch

from nerfstudio.engine.trainer import Trainer, TrainerConfig
from nerfstudio.utils.rich_utils import CONSOLE

from dataparsers.stream import DataError
from tracker.signals import exit_code, signal_name, signum_of, stop_signals_as_interrupt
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
    _mapping_start: Optional[float] = None
    _keyframes_at_start: int = 0

    def train(self) -> None:
        """nerfstudio's training loop while the front end streams keyframes in. A front-end failure stops the run
        with its error, and Ctrl-C, SIGTERM or SIGHUP stop it cleanly (exit status 128 + the signal's number), each
        after saving a checkpoint and the trajectories so far."""
        from nerfvo_method.frontend.relay import FrontendError
        from nerfvo_method.frontend.keyframe_store import StoreClosed

        self._mapping_start = time.perf_counter()
        datamanager = self.pipeline.datamanager
        self._keyframes_at_start = datamanager.store.count
        try:
            with stop_signals_as_interrupt():
                super().train()
        except (FrontendError, StoreClosed) as err:
            datamanager.shutdown()
            self.save_checkpoint(self.step)
            raise SystemExit(f"nerfvo: {err}") from None
        except KeyboardInterrupt as interrupt:
            signum = signum_of(interrupt)
            CONSOLE.print(f"nerfvo: {signal_name(signum)} at step {self.step}; saving the checkpoint and the "
                          "trajectories so far")
            datamanager.shutdown()
            self.save_checkpoint(self.step)
            raise SystemExit(exit_code(signum)) from None
        finally:
            datamanager.shutdown()

    def _after_train(self) -> None:
        # Mapping may finish its iterations before the tracker reaches the last frame: the final checkpoint and
        # trajectories wait for it (the late keyframes get the tracker's poses).
        frontend = self.pipeline.datamanager.frontend
        if frontend is not None and not frontend.done.is_set():
            CONSOLE.print("nerfvo: mapping iterations done; waiting for the tracker to finish the sequence")
        self.pipeline.datamanager.finish()
        self.pipeline.live_view.update(step=self.step, force=True)
        super()._after_train()

    def _init_viewer_state(self) -> None:
        # A streaming run's dataset is one placeholder camera per frame; its keyframes are drawn by the live view as
        # they arrive, so nerfstudio's start-up drawing of the training cameras is skipped.
        if self.viewer_state is not None and self.pipeline.streaming:
            config = self.viewer_state.config
            shown, config.max_num_display_images = config.max_num_display_images, 0
            try:
                super()._init_viewer_state()
            finally:
                config.max_num_display_images = shown
            # nerfstudio then moves its training-camera frustums after each render, and with none drawn it indexes
            # the camera optimizer with an empty float tensor (an IndexError once a browser is connected); the live
            # view moves the keyframes' frustums instead.
            self.viewer_state.update_camera_poses = lambda: None
        else:
            super()._init_viewer_state()

    def save_checkpoint(self, step: int) -> None:
        super().save_checkpoint(step)
        # The refined poses go beside the checkpoint, in the tracker's world, with the mapping's running figures.
        self.pipeline.write_refined_trajectory(self.base_dir)
        self._write_runtime(step)

    def _write_runtime(self, step: int) -> None:
        seconds = time.perf_counter() - self._mapping_start if self._mapping_start is not None else float("nan")
        iterations = step + 1 - self._start_step
        runtime = {
            "mapping_iterations": step + 1,
            "mapping_seconds": seconds,
            "mapping_iterations_per_second": iterations / seconds if seconds > 0 else float("nan"),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "device": str(self.device),
            "keyframes": self.pipeline.datamanager.store.count,
            "keyframes_when_mapping_started": self._keyframes_at_start,
        }
        if torch.cuda.is_available() and str(self.device).startswith("cuda"):
            runtime["peak_gpu_memory_mib"] = torch.cuda.max_memory_allocated() / 2**20
        (self.base_dir / "runtime_mapping.json").write_text(json.dumps(runtime, indent=2) + "\n")

    def setup(self, *args, **kwargs) -> None:
        try:
            super().setup(*args, **kwargs)
        except DataError as err:
            raise SystemExit(f"nerfvo: {err}") from None
