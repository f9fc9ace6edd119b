"""Tracking benchmark: ATE RMSE (Sim(3), evo) and fps of nerfvo-track's tracker, and of COLMAP as the peer.

    .venv/bin/python benchmarks/track_benchmark.py [--frames 300] [--colmap] [--keyframe-threshold 4]
        [--sequences 7scenes synthetic-seed0] [--tracker-seeds 0 1 2] [--set klt_highpass_sigma=24 huber_px=0.5]

Sequences: three synthetic rooms (seeds 0, 1, 2; 320x240) and the 7-Scenes frames in ../shared/data (at 320x240).
Prints a markdown table; with several tracker seeds (the random draw of patch candidates) each cell lists one value
per seed. `--set` overrides tracker settings (TrackerConfig fields). fps counts the frames' tracking, as a camera
streams them; "end" is the time `terminate()` takes after the last frame (the whole-sequence bundle adjustment).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path


from dataparsers.detect import open_stream
from dataparsers.synthetic.writer import generate_sequence
from tracker.config import TrackerConfig
from tracker.native_kernels import load_kernels
from tracker.run import tracker_for
from tracker.trajectory_error import ate

REPO = Path(__file__).resolve().parents[1]


SEQUENCES = ("synthetic-seed0", "synthetic-seed1", "synthetic-seed2", "7scenes")


def sequences(frames: int, cache: Path, wanted=SEQUENCES):
    for seed in (0, 1, 2):
        if f"synthetic-seed{seed}" not in wanted:
            continue
        root = cache / f"synthetic-seed{seed}-{frames}"
        if not (root / "traj.txt").is_file():
            generate_sequence(root, frames, 320, 240, seed)
        yield f"synthetic seed {seed}", open_stream(root)
    sevenscenes = REPO.parent / "shared" / "data" / "7scenes-redkitchen-0000-0399"
    if "7scenes" in wanted and sevenscenes.is_dir():
        yield "7-Scenes redkitchen 0-399", open_stream(sevenscenes, resize=(320, 240))


def setting(text: str) -> tuple[str, object]:
    """'name=value' -> (name, value typed as TrackerConfig's field)."""
    name, _, value = text.partition("=")
    if name not in TrackerConfig.__dataclass_fields__:
        raise argparse.ArgumentTypeError(f"{name!r} is not a TrackerConfig field")
    default = getattr(TrackerConfig(), name)
    if default is None:  # an Optional number
        return name, int(value) if value.lstrip("-").isdigit() else float(value)
    kind = type(default)
    if kind is bool:
        if value.lower() not in ("true", "false", "1", "0"):
            raise argparse.ArgumentTypeError(f"{name} takes true or false, got {value!r}")
        return name, value.lower() in ("true", "1")
    return name, (value if kind is str else kind(float(value)) if kind is int else kind(value))


def track_timed(stream, config: TrackerConfig):
    """(the trajectory, seconds of the frames' tracking, seconds of `terminate`: the final window optimisation and the
    whole-sequence bundle adjustment): the frames decoded beforehand, outside the timing, as a camera would."""
    images = [stream.image(i) for i in range(len(stream))]
    tracker = tracker_for(stream, config)
    start = time.perf_counter()
    for record, image in zip(stream.records, images):
        tracker(record.timestamp, image)
    streamed = time.perf_counter()
    trajectory, _ = tracker.terminate()
    return trajectory, streamed - start, time.perf_counter() - streamed


def run_tracker(stream, config: TrackerConfig):
    trajectory, seconds, end = track_timed(stream, config)
    error = ate(trajectory.world_from_cam, stream.gt_poses()).rmse
    return error, len(stream) / seconds, end, int(trajectory.keyframe.sum()), int(trajectory.lost.sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--colmap", action="store_true", help="also run COLMAP (needs pycolmap)")
    parser.add_argument("--keyframe-threshold", type=float, default=TrackerConfig.keyframe_threshold)
    parser.add_argument("--cache", type=Path, default=REPO / "data" / "bench")
    parser.add_argument("--sequences", nargs="+", default=list(SEQUENCES), choices=SEQUENCES)
    parser.add_argument("--tracker-seeds", nargs="+", type=int, default=[TrackerConfig.seed])
    parser.add_argument("--set", nargs="+", type=setting, default=[], metavar="FIELD=VALUE")
    args = parser.parse_args()
    config = replace(TrackerConfig(), keyframe_threshold=args.keyframe_threshold, **dict(args.set))
    rows = ["| sequence | frames | nerfvo ATE (m) | nerfvo fps | nerfvo end (s) | keyframes | lost | COLMAP ATE (m) | "
            "COLMAP registered | COLMAP fps |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    load_kernels()  # built (or found) before any timing
    for name, stream in sequences(args.frames, args.cache, args.sequences):
        per_seed = [run_tracker(stream, replace(config, seed=seed)) for seed in args.tracker_seeds]
        ate_cell, fps, end, keyframes, lost = (" / ".join(fmt.format(r[k]) for r in per_seed)
                                               for k, fmt in enumerate(("{:.4f}", "{:.1f}", "{:.1f}", "{}", "{}")))
        colmap = ["-", "-", "-"]
        if args.colmap:
            sys.path.insert(0, str(REPO))
            from benchmarks.colmap_peer import run_colmap

            registered, poses, seconds = run_colmap(stream)
            if registered.sum() >= 3:
                c_ate = ate(poses[registered], stream.gt_poses()[registered]).rmse
                colmap = [f"{c_ate:.4f}", f"{registered.sum()}/{len(stream)}", f"{len(stream) / seconds:.2f}"]
            else:
                colmap = ["failed", f"{registered.sum()}/{len(stream)}", f"{len(stream) / seconds:.2f}"]
        rows.append(f"| {name} | {len(stream)} | {ate_cell} | {fps} | {end} | {keyframes} | {lost} | "
                    + " | ".join(colmap) + " |")
        print(rows[-1], flush=True)
    print(f"\nkeyframe threshold {config.keyframe_threshold}, {config.patches_per_frame} patches per frame, tracker seeds "
          f"{args.tracker_seeds}, settings {dict(args.set) or 'default'}; "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
