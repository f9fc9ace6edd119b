"""The trainer: chooses the device profile before the config is saved, turns data errors into one clear line, keeps
the run's log, reuses a resumed run's tracking and marks a run that failed."""

from __future__ import annotations

import json
import logging
import resource
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional, Type

import torch
import tyro

from nerfstudio.engine.trainer import Trainer, TrainerConfig
from nerfstudio.utils import writer
from nerfstudio.utils.misc import step_check

from dataparsers.stream import DataError
from tracker.signals import exit_code, signal_name, signum_of, stop_signals_as_interrupt
from nerfvo_method.dataparser import NerfVODataParserConfig
from nerfvo_method.frontend.run_log import LOG_NAME, log_to_run_dir, say, stop_logging
from nerfvo_method.profiles import Profile, resolve_profile
from nerfvo_method.run_location import follow_moved_run

LOGGER = logging.getLogger("nerfvo.trainer")
FAILED = "failed.txt"
"""Written into a run's folder when the run fails: the reason."""

LayoutName = Literal[
    "nerfvo-data", "nerfvo-replica", "nerfvo-tum", "nerfvo-scannet", "nerfvo-kitti", "nerfvo-7scenes", "nerfvo-images"
]
"""The dataparser names nerfvo registers with nerfstudio (pyproject.toml), each one of its layouts."""


def apply_layout(layout: LayoutName, parser: NerfVODataParserConfig) -> None:
    """Sets the dataparser's format from a dataparser name given as `ns-train nerfvo NAME`; a name and a different
    --pipeline.datamanager.dataparser.format together are an error."""
    named = "auto" if layout == "nerfvo-data" else layout.removeprefix("nerfvo-")
    if named == "auto" or named == parser.format:
        return
    if parser.format != "auto":
        raise SystemExit(
            f"nerfvo: the layout is given twice: '{layout}' and --pipeline.datamanager.dataparser.format "
            f"{parser.format}; give one"
        )
    parser.format = named


@dataclass
class NerfVOTrainerConfig(TrainerConfig):
    """nerfstudio's trainer configuration with a device profile."""

    _target: Type = field(default_factory=lambda: NerfVOTrainer)
    layout: tyro.conf.Positional[LayoutName] = "nerfvo-data"
    """The data's layout by its dataparser name, as --pipeline.datamanager.dataparser.format names it; nerfvo reads
    every sequence itself, so nerfstudio's own dataparsers are not choices."""
    profile: Profile = "auto"
    """'paper': the paper's nerfacto (for CUDA); 'cpu': a shrunken nerfacto that trains usably on a CPU;
    'auto': 'paper' when a GPU is present, else 'cpu'."""
    minutes_per_save: float = 5.0
    """A checkpoint (and the trajectories) at least this often, in minutes, besides every --steps-per-save steps."""

    def resolve(self) -> None:
        """Applies the profile once (the saved config holds the resolved one) and checks that the data opens."""
        if self.profile == "auto":
            self.profile = resolve_profile(self, "auto")
            say(f"nerfvo: using the '{self.profile}' profile on {self.machine.device_type}")
        else:
            resolve_profile(self, self.profile)
        datamanager = self.pipeline.datamanager
        apply_layout(self.layout, datamanager.dataparser)
        if datamanager.data is not None:  # the --data alias
            datamanager.dataparser.data = datamanager.data
        if datamanager.dataparser.run_dir is None:
            # Tracking results live beside config.yml, so that ns-viewer / ns-export read them back.
            datamanager.dataparser.run_dir = self.get_base_dir()
        try:
            datamanager.dataparser.open()
        except DataError as err:
            raise SystemExit(f"nerfvo: {err}") from None

    def get_base_dir(self) -> Path:
        """The run's folder: where its config.yml lies when it was loaded from a copied or moved run, else the one
        its names make (nerfstudio's); ns-viewer and ns-export find the checkpoint and the tracking through it."""
        stored = super().get_base_dir()
        if follow_moved_run(self, stored):
            return super().get_base_dir()
        return stored

    def save_config(self) -> None:
        # ns-train calls this once, after parsing the command line and before training starts.
        self.resolve()
        super().save_config()


class NerfVOTrainer(Trainer):
    config: NerfVOTrainerConfig
    _mapping_start: Optional[float] = None
    _keyframes_at_start: int = 0
    _saved_at: float = float("inf")
    """perf_counter() of the last checkpoint (of the start of training before the first)."""

    def train(self) -> None:
        """nerfstudio's training loop while the front end streams keyframes in. A front-end failure stops the run
        with its error, and Ctrl-C, SIGTERM or SIGHUP stop it cleanly (exit status 128 + the signal's number), each
        after saving a checkpoint and the trajectories so far."""
        from nerfvo_method.frontend.relay import FrontendError
        from nerfvo_method.frontend.keyframe_store import StoreClosed

        self._mapping_start = self._saved_at = time.perf_counter()
        datamanager = self.pipeline.datamanager
        self._keyframes_at_start = datamanager.store.count
        try:
            with stop_signals_as_interrupt():
                super().train()
        except (FrontendError, StoreClosed) as err:
            datamanager.shutdown()
            self.save_checkpoint(self.step)
            self._fail(str(err))
        except KeyboardInterrupt as interrupt:
            signum = signum_of(interrupt)
            say(f"nerfvo: {signal_name(signum)} at step {self.step}; saving the checkpoint and the trajectories so far")
            datamanager.shutdown()
            self.save_checkpoint(self.step)
            raise SystemExit(exit_code(signum)) from None
        except Exception as err:
            self._fail(f"{type(err).__name__}: {err}", keep_traceback=True)
            raise
        finally:
            datamanager.shutdown()
            self._stop_log()

    def _after_train(self) -> None:
        # Mapping may finish its iterations before the tracker reaches the last frame: the final checkpoint and
        # trajectories wait for it (the late keyframes get the tracker's poses).
        frontend = self.pipeline.datamanager.frontend
        if frontend is not None and not frontend.done.is_set():
            say("nerfvo: mapping iterations done; waiting for the tracker to finish the sequence")
        self.pipeline.datamanager.finish()
        self.pipeline.live_view.update(step=self.step, force=True)
        if self.config.max_num_iterations == 0:
            # Tracking only (nerfvo-process without --refine): nerfstudio's console stats need a step and a
            # non-zero iteration count that no training iteration has set.
            writer.GLOBAL_BUFFER.setdefault("step", self.step)
            writer.GLOBAL_BUFFER["max_iter"] = max(1, writer.GLOBAL_BUFFER.get("max_iter", 0))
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
        self._saved_at = time.perf_counter()
        # The refined poses go beside the checkpoint, in the tracker's world, with the mapping's running figures.
        self.pipeline.write_refined_trajectory(self.base_dir)
        self._write_runtime(step)

    def _write_runtime(self, step: int) -> None:
        seconds = time.perf_counter() - self._mapping_start if self._mapping_start is not None else float("nan")
        iterations = step + 1 - self._start_step
        runtime = {
            "mapping_iterations": step + 1,
            "mapping_iterations_this_run": iterations,  # (a resumed run counts on from its checkpoint's step)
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
        """nerfstudio's setup, with the run's log started first and a resumed run's finished tracking reused."""
        from nerfvo_method.resume import reuse_tracking, run_of_checkpoint

        self._log = log_to_run_dir(self.base_dir)
        previous = run_of_checkpoint(self.config.load_dir, self.config.load_checkpoint)
        if previous is not None and not self.config.pipeline.datamanager.dataparser.fixed_poses:
            if reuse_tracking(previous, self.base_dir):
                say(f"nerfvo: resuming from {previous}: its keyframes and poses are reused, not tracked again")
        try:
            super().setup(*args, **kwargs)
        except DataError as err:
            self._fail(str(err))
        except Exception as err:
            self._fail(f"{type(err).__name__}: {err}", keep_traceback=True)
            raise

    def train_iteration(self, step: int):
        out = super().train_iteration(step)
        if step_check(step, self.config.logging.steps_per_log, run_at_zero=True):
            self._put_tracking_scalars(step)
        if time.perf_counter() - self._saved_at > 60.0 * self.config.minutes_per_save:
            self.save_checkpoint(step)  # a slow run's cadence in time: nerfstudio's is in steps only
        return out

    def _put_tracking_scalars(self, step: int) -> None:
        """The tracker's progress in nerfstudio's writer (tensorboard, wandb, ...) under 'Tracking'."""
        datamanager = self.pipeline.datamanager
        frontend = datamanager.frontend
        if frontend is None:
            return
        status = frontend.status()
        trajectory = frontend.trajectory()
        writer.put_dict(name="Tracking", step=step, scalar_dict={
            "frames": status.frames, "fps": status.fps, "keyframes": datamanager.store.count,
            "lost_frames": int(trajectory.lost.sum()) if trajectory is not None else 0,
        })

    def _fail(self, reason: str, keep_traceback: bool = False) -> None:
        """Marks the run's folder as failed (`failed.txt`, the reason) or, where the run wrote nothing but its config
        and log, removes it; then exits with the reason (unless the caller re-raises for the traceback)."""
        LOGGER.info("the run failed: %s", reason)  # (the console gets it once, from the exit below)
        self._stop_log()
        base = Path(self.base_dir)
        kept = [p for p in base.rglob("*") if p.is_file() and p.name not in ("config.yml", LOG_NAME)] \
            if base.is_dir() else []
        if base.is_dir() and not kept:
            shutil.rmtree(base, ignore_errors=True)
            reason = f"{reason} (nothing was computed; {base} removed)"
        elif base.is_dir():
            (base / FAILED).write_text(reason + "\n")
        if not keep_traceback:
            raise SystemExit(f"nerfvo: {reason}") from None

    def _stop_log(self) -> None:
        log = getattr(self, "_log", None)
        if log is not None:
            stop_logging(log)
            self._log = None
