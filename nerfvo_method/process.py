"""`nerfvo-process DATA OUT`: nerfstudio's COLMAP-free front end. Tracks a sequence (a video, an image folder with
calib.txt, any dataset the project reads), optionally refines the keyframe poses with nerfvo's mapping, and writes a
nerfstudio dataset that any method trains on (`ns-train nerfacto --data OUT`).

    OUT/transforms.json, images/, images_2/, images_4/, depth/, sparse_pc.ply   the dataset (dataset_export.py)
    OUT/nerfvo/                                                                  the nerfvo run it came from: the
                                                                                 tracking (keyframes, trajectories);
                                                                                 with --refine, config.yml and the
                                                                                 checkpoint too

--refine 0 runs the front end alone (`frontend.standalone`: no nerfstudio import, no trainer); --refine N the whole
`ns-train nerfvo` configuration, which replays a finished tracking already in OUT/nerfvo rather than tracking again.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import tyro

from dataparsers.selection import FrameSelection
from nerfvo_method.manhattan import Orientation
from tracker.config import TrackerConfig
from nerfvo_method.dense.stage import DenseStageConfig

if TYPE_CHECKING:
    from dataparsers.stream import FrameStream
    from nerfvo_method.dataset_export import KeyframeDigest

RUN_FOLDER = "nerfvo"
"""The nerfvo run's folder inside OUT (config.yml, keyframes, trajectories: ns-viewer and nerfvo-eval read it)."""


@dataclass
class ProcessArgs:
    """Tracks a sequence and writes it as a nerfstudio dataset with nerfvo's poses (no COLMAP)."""

    data: tyro.conf.Positional[Path]
    """Video file, image folder (with calib.txt: fx fy cx cy [k1 k2 p1 p2 [k3]]) or dataset folder."""
    output_dir: tyro.conf.Positional[Path]
    """Folder for the dataset (created)."""
    frames: str = "keyframes"
    """Frames written: 'keyframes' (with their depth priors), 'all' tracked frames, or 'every-N'."""
    refine: int = 0
    """Mapping iterations that refine the keyframe poses (the joint pose optimisation); 0: the tracker's poses."""
    orientation: Orientation = "planes"
    """'planes': the world turned so that the floor is level and the walls face the axes; 'tracker': kept as tracked."""
    selection: tyro.conf.OmitArgPrefixes[FrameSelection] = field(default_factory=FrameSelection)
    """Which frames are read (--format, --calibration, --start, --end, --stride, --resize, --skip-bad-frames)."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """The tracker's settings."""
    dense: DenseStageConfig = field(default_factory=DenseStageConfig)
    """The dense prior of each keyframe (its depth is written as depth/)."""


def run_config(args: ProcessArgs):
    """The `ns-train nerfvo` configuration that tracks (and with --refine maps) args.data into OUT/nerfvo."""
    from nerfvo_method.method import build_method

    config = build_method().config
    config.output_dir, config.experiment_name, config.timestamp = Path(args.output_dir), "", ""
    config.method_name = RUN_FOLDER
    config.max_num_iterations = args.refine
    config.steps_per_save = max(args.refine, 1)
    config.vis = "tensorboard"
    datamanager = config.pipeline.datamanager
    for item in dataclasses.fields(FrameSelection):
        setattr(datamanager.dataparser, item.name, getattr(args.selection, item.name))
    datamanager.dataparser.data = Path(args.data)
    datamanager.tracker, datamanager.dense = args.tracker, args.dense
    datamanager.orientation = args.orientation
    return config


def train(config) -> None:
    """What `ns-train` runs per process (nerfstudio's `train_loop`: seeds, trainer setup, training), without
    importing `nerfstudio.scripts.train`, whose import of every registered method costs 5-6 s on a 2-core CPU."""
    import random

    import numpy as np
    import torch

    random.seed(config.machine.seed)
    np.random.seed(config.machine.seed)
    torch.manual_seed(config.machine.seed)
    trainer = config.setup(local_rank=0, world_size=1)
    trainer.setup()
    trainer.train()


def process(args: ProcessArgs, console) -> Path:
    """Runs the tracking (and mapping) and writes the dataset; returns the path of transforms.json. Stopped by a
    signal, it writes the dataset from what was computed, then exits with the signal's status."""
    from nerfvo_method.dataset_export import parse_frames

    parse_frames(args.frames)  # a wrong --frames fails before tracking, not after
    try:
        Path(args.output_dir).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SystemExit(f"nerfvo-process: {args.output_dir}: the output folder cannot be made ({err})") from None
    started = time.perf_counter()
    outcome = (_track_only if args.refine == 0 else _track_and_refine)(args, console)
    path = _write(args, outcome, started, console)
    if outcome.failure is not None:
        raise SystemExit(f"nerfvo-process: {outcome.failure}; the dataset holds what was tracked before it")
    if outcome.stopped is not None:
        raise SystemExit(outcome.stopped)
    return path


@dataclass
class _Outcome:
    """What tracking (and mapping) left for the dataset's writing."""

    run_dir: Path
    """The nerfvo run's folder."""
    failure: Optional[str] = None
    """Why tracking stopped early, or None."""
    stopped: Optional[int] = None
    """The stop signal's exit status, or None."""
    stream: Optional[FrameStream] = None
    """The frame stream where it was opened already, else None."""
    digest: Optional[KeyframeDigest] = None
    """The digest of the run's keyframes where it was made already, else None."""
    images_written: dict = field(default_factory=dict)
    """The (width, height) of each stream position whose dataset images were written during the tracking."""


def _track_only(args: ProcessArgs, console) -> _Outcome:
    """--refine 0: the front end alone (`frontend.standalone`), without nerfstudio. A finished tracking already in
    OUT/nerfvo is reused."""
    from dataparsers.stream import DataError
    from nerfvo_method.dataset_export import parse_frames
    from nerfvo_method.dataset_images import FrameImageWriter
    from nerfvo_method.frontend.standalone import MIN_KEYFRAMES, run_frontend
    from nerfvo_method.resume import unfinished_tracking
    from nerfvo_method.dataset_export import run_digest
    from nerfvo_method.scene_transform import SCENE_TRANSFORM, SceneTransform
    from tracker.signals import exit_code

    run_dir = Path(args.output_dir) / RUN_FOLDER
    if unfinished_tracking(run_dir) is None:
        console.print(f"nerfvo-process: {run_dir} holds a finished tracking; the dataset is written from it "
                      "(remove that folder to track again)")
        return _Outcome(run_dir)
    try:
        stream = args.selection.open_stream(args.data)
        every = parse_frames(args.frames)
        # The frames' images are written into the dataset while they are tracked (their poses come at the end).
        images = None if every is None else FrameImageWriter(args.output_dir, stream, range(0, len(stream), every))
        try:
            if images is not None:
                images.start()
            run = run_frontend(stream, args.tracker, args.dense, run_dir, console)
        finally:
            written = {} if images is None else images.stop()
    except DataError as err:
        raise SystemExit(f"nerfvo-process: {err}") from None
    digest = None  # made once here where finished, else by the dataset's writing (which names what is missing)
    if run.world_from_cam is not None:  # finished: a later --refine N replays this tracking (the dataparser's replay)
        digest = run_digest(run_dir)
        rotation = digest.planes.frame().rotation if args.orientation == "planes" else None
        SceneTransform.from_cameras(run.world_from_cam, scene_extent=run.median_patch_depth, rotation=rotation).save(
            run_dir / SCENE_TRANSFORM)
    if run.signum is not None:
        console.print("nerfvo-process: stopped; writing the dataset from what was tracked so far")
    if run.failure is not None and run.keyframes < MIN_KEYFRAMES:
        raise SystemExit(f"nerfvo-process: {run.failure}; no dataset written (the tracking is in {run_dir})")
    return _Outcome(run_dir, run.failure, None if run.signum is None else exit_code(run.signum), stream, digest,
                    written)


def _track_and_refine(args: ProcessArgs, console) -> _Outcome:
    """--refine N: the whole `ns-train nerfvo` run, N mapping iterations."""
    config = run_config(args)
    run_dir = config.get_base_dir()
    config.save_config()  # resolves the profile and opens the data: a data error is one line here
    try:
        train(config)
    except SystemExit as stop:
        # A stop signal (exit status 128 + its number) has saved a checkpoint and the trajectories so far: the
        # dataset is written from them. Any other exit (a failure, already said) ends here.
        if not (isinstance(stop.code, int) and stop.code > 128 and (run_dir / "keyframes.txt").is_file()):
            raise
        console.print("nerfvo-process: stopped; writing the dataset from what was tracked and refined so far")
        return _Outcome(run_dir, stopped=stop.code)
    return _Outcome(run_dir)


def _write(args: ProcessArgs, outcome: _Outcome, started: float, console) -> Path:
    """Writes the dataset from the run in `outcome.run_dir` and says what was written; the frames are opened here
    when frames other than the keyframes are written and `outcome` has no stream."""
    from dataparsers.stream import DataError
    from nerfvo_method.dataset_export import export_dataset
    from tracker.trajectory_io import read_lost_timestamps, read_reinitialised_timestamps

    run_dir, stream = outcome.run_dir, outcome.stream
    tracked = time.perf_counter() - started
    runtime_path = run_dir / "runtime_tracking.json"
    runtime = json.loads(runtime_path.read_text()) if runtime_path.is_file() else {}
    lost = read_lost_timestamps(run_dir / "trajectory_tracking.txt")
    reinitialised = read_reinitialised_timestamps(run_dir / "trajectory_tracking.txt")
    if stream is None and args.frames != "keyframes":
        try:
            stream = args.selection.open_stream(args.data)
        except DataError as err:
            raise SystemExit(f"nerfvo-process: the frames cannot be read again for --frames {args.frames}: {err}") \
                from None
    try:
        path = export_dataset(run_dir, args.output_dir, "refined" if args.refine > 0 else "tracking", args.frames,
                              stream=stream, orientation=args.orientation, digest=outcome.digest,
                              images_written=outcome.images_written)
    except OSError as err:
        raise SystemExit(f"nerfvo-process: {err}") from None
    transforms = json.loads(path.read_text())
    written = len(transforms["frames"])
    if "orientation" in transforms:
        console.print(f"nerfvo-process: the dataset's world: {transforms['orientation']}")
    console.print(
        f"nerfvo-process: {written} frames written to {path} ({runtime.get('tracking_frames', '?')} tracked at "
        f"{runtime.get('tracking_fps', float('nan')):.1f} fps, {runtime.get('keyframes', '?')} keyframes, "
        f"{len(lost)} lost"
        + (f": timestamps {' '.join(f'{t:g}' for t in lost[:20])}{' ...' if len(lost) > 20 else ''}" if len(lost) else "")
        + f"); {time.perf_counter() - started:.0f} s in all "
        f"({tracked:.0f} s tracking{' and mapping' if args.refine else ''})\n"
        f"next: ns-train nerfacto --data {args.output_dir}"
    )
    if len(reinitialised):
        console.print(f"[yellow]nerfvo-process: tracking was re-initialised after a loss at timestamps "
                      f"{' '.join(f'{t:g}' for t in reinitialised)}: the {len(reinitialised) + 1} segments are not "
                      "joined (each has its own origin and scale), so the dataset's poses do not agree across them")
    return path


def entrypoint() -> None:
    from rich.console import Console

    raise SystemExit(0 if process(tyro.cli(ProcessArgs), Console(soft_wrap=True)) else 1)


if __name__ == "__main__":
    entrypoint()
