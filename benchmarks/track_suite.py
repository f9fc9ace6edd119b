"""Generalisation suite of the tracker: generated sequences in a tuning half and a validation half (the same mix of
motions, textures and sensors in other rooms and paths), and the real sequences in ../shared/data.

    .venv/bin/python benchmarks/track_suite.py [--halves tuning validation real] [--frames 150]
        [--set newest_pose_iterations=0 ...] [--plots DIR] [--colmap] [--only forward KITTI]

Settings are chosen on the tuning half and reported on the validation half, which is not looked at while choosing.
Prints one markdown row per sequence (ATE RMSE in cm and in % of the path length, frames lost, fps of tracking
alone, frames decoded beforehand, and the seconds `terminate()` takes after the last frame: the whole-sequence
bundle adjustment), the rotation error, and a summary per half (median and worst % of path, the
sequences not tracked: over 2 % of the path, or over 1 degree for a camera turned on the spot, frames lost); `--plots DIR` saves a top view per sequence; `--colmap` adds COLMAP's ATE on the real sequences (minutes).
"""

from __future__ import annotations

import argparse
import resource
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.track_benchmark import setting, track_timed  # noqa: E402
from dataparsers.detect import open_stream  # noqa: E402
from dataparsers.synthetic.variation import Variation  # noqa: E402
from dataparsers.synthetic.writer import generate_sequence  # noqa: E402
from tracker.config import TrackerConfig  # noqa: E402
from tracker.native_kernels import load_kernels  # noqa: E402
from tracker.trajectory_error import ate, rotation_rms_deg  # noqa: E402
from tracker.trajectory_plot import trajectory_top_view  # noqa: E402

SHARED = REPO.parent / "shared" / "data"
MOTIONS = [("handheld", 1.0), ("handheld", 2.0), ("handheld", 3.0), ("handheld", 4.5), ("rotation", 2.0),
           ("rotation", 4.0)]
"""(motion, speed): about 0.5, 1, 1.5, 2.3 degrees a frame hand-held (7 mm to 3 cm), and turns on the spot."""
TEXTURES = ["procedural", "smooth", "photos"]
SENSORS = [dict(), dict(exposure=0.3, noise=2.0), dict(blur=3, noise=2.0), dict(exposure=0.2)]
FORWARD = [(1.0, dict(exposure=0.2, noise=2.0)), (4.0, dict(blur=3, noise=2.0))]
"""(speed, sensor) of the street sequences: 0.3 and 1.2 m a frame at 85 degrees of field of view, one left turn."""


@dataclass(frozen=True)
class Case:
    name: str
    half: str
    seed: int
    variation: Variation


def generated_cases(photos: Path) -> list[Case]:
    """14 variations, each once per half: seeds 10-23 tune, seeds 40-53 validate (rooms, streets and paths of their
    own); the first 12 in rooms, the last 2 on streets."""
    variations = []
    for j in range(12):
        motion, speed = MOTIONS[j % len(MOTIONS)]
        texture = TEXTURES[j % len(TEXTURES)]
        variations.append((motion, speed, texture, SENSORS[j % len(SENSORS)]))
    variations += [("forward", speed, "procedural", sensor) for speed, sensor in FORWARD]
    cases = []
    for j, (motion, speed, texture, sensor) in enumerate(variations):
        variation = Variation(motion=motion, speed=speed, texture=texture,
                              photos=photos if texture == "photos" else None, **sensor)
        label = f"{motion} x{speed:g} {texture}" + "".join(f" {k}={v:g}" for k, v in sensor.items())
        for half, seed in (("tuning", 10 + j), ("validation", 40 + j)):
            cases.append(Case(f"{label} (seed {seed})", half, seed, variation))
    return cases


def photo_folder(cache: Path) -> Path:
    """Every 50th 7-Scenes frame (where ../shared/data has them) as the photographs tiled on the walls."""
    folder = cache / "photos"
    source = SHARED / "7scenes-redkitchen-0000-0399"
    if not folder.is_dir() and source.is_dir():
        import shutil

        folder.mkdir(parents=True)
        for path in sorted(source.glob("frame-*.color.jpg"))[::50]:
            shutil.copy(path, folder / path.name)
    return folder


def open_case(case: Case, frames: int, cache: Path):
    root = cache / f"seed{case.seed}-{frames}"
    if not (root / "traj.txt").is_file():
        generate_sequence(root, frames, 320, 240, case.seed, variation=case.variation)
    return open_stream(root)


def real_sequences():
    kitchen = SHARED / "7scenes-redkitchen-0000-0399"
    if kitchen.is_dir():
        for stride in (1, 2):
            yield f"7-Scenes redkitchen 0-399, stride {stride}", open_stream(kitchen, stride=stride)
    kitti = SHARED / "kitti-snippet-1"
    if kitti.is_dir():
        yield "KITTI snippet 1 (51 frames)", open_stream(kitti)


def path_length(world_from_cam: np.ndarray) -> float:
    valid = np.all(np.isfinite(world_from_cam.reshape(len(world_from_cam), -1)), axis=1)
    centres = world_from_cam[valid, :3, 3]
    return float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum())


def rotation_error_deg(estimate: np.ndarray, gt: np.ndarray) -> float:
    """RMS over the frames of the angle between the estimated and the true rotation since the first frame (no
    alignment: it is the same in any world frame and at any scale), degrees."""
    valid = np.flatnonzero(np.all(np.isfinite(gt.reshape(len(gt), -1)), axis=1))
    first = valid[0]
    rel_gt = np.einsum("ji,njk->nik", gt[first, :3, :3], gt[valid, :3, :3])
    rel_est = np.einsum("ji,njk->nik", estimate[first, :3, :3], estimate[valid, :3, :3])
    return rotation_rms_deg(rel_est, rel_gt)


def track(stream, config: TrackerConfig, plot: Path | None) -> dict:
    trajectory, seconds, end = track_timed(stream, config)
    gt = stream.gt_poses()
    error = ate(trajectory.world_from_cam, gt)
    length = path_length(gt)
    if plot is not None:
        valid = np.all(np.isfinite(gt.reshape(len(gt), -1)), axis=1)
        trajectory_top_view(plot, gt[valid, :3, 3],
                            {"nerfvo-track": error.alignment.points(trajectory.world_from_cam[valid, :3, 3])})
    return dict(ate_cm=100 * error.rmse, percent=100 * error.rmse / max(length, 1e-9), length_m=length,
                rotation_deg=rotation_error_deg(trajectory.world_from_cam, gt),
                lost=int(trajectory.lost.sum()), frames=len(stream), fps=len(stream) / seconds, end_s=end,
                keyframes=int(trajectory.keyframe.sum()))


def colmap_ate(stream) -> str:
    from benchmarks.colmap_peer import run_colmap

    registered, poses, seconds = run_colmap(stream)
    if registered.sum() < 3:
        return f"failed ({registered.sum()}/{len(stream)})"
    error = ate(poses[registered], stream.gt_poses()[registered]).rmse
    return f"{100 * error:.2f} cm ({registered.sum()}/{len(stream)}, {seconds:.0f} s)"


ON_THE_SPOT_M = 0.1
"""A path shorter than this (a camera turned on the spot) is judged by its rotation: the % of a few centimetres of
shake says nothing."""


def tracked(result: dict) -> bool:
    """Within 2 % of the path length, or, turned on the spot, within 1 degree of rotation RMS."""
    if result["length_m"] < ON_THE_SPOT_M:
        return result["rotation_deg"] <= 1.0
    return result["percent"] <= 2.0


def summary(half: str, results: list[dict]) -> str:
    moving = [r["percent"] for r in results if r["length_m"] >= ON_THE_SPOT_M] or [float("nan")]
    turning = [r["rotation_deg"] for r in results if r["length_m"] < ON_THE_SPOT_M] or [float("nan")]
    return (f"| {half} | {len(results)} | {np.median(moving):.2f} % | {np.max(moving):.2f} % | "
            f"{np.max(turning):.2f} | {sum(not tracked(r) for r in results)} | {sum(r['lost'] for r in results)} | "
            f"{np.median([r['fps'] for r in results]):.1f} |")


def holds_a_word(name: str, words: Optional[list[str]]) -> bool:
    """Whether a sequence's name holds one of `words` (`--only`; None: every sequence)."""
    return words is None or any(word in name for word in words)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--halves", nargs="+", default=["tuning", "validation", "real"],
                        choices=["tuning", "validation", "real"])
    parser.add_argument("--frames", type=int, default=150, help="frames of each generated sequence")
    parser.add_argument("--cache", type=Path, default=REPO / "data" / "suite")
    parser.add_argument("--plots", type=Path, default=None, help="folder for a top view of each sequence")
    parser.add_argument("--set", nargs="+", type=setting, default=[], metavar="FIELD=VALUE")
    parser.add_argument("--colmap", action="store_true", help="COLMAP's ATE on the real sequences (needs pycolmap)")
    parser.add_argument("--only", nargs="+", default=None, metavar="WORD",
                        help="only the sequences whose name holds one of these words (e.g. forward KITTI)")
    args = parser.parse_args()
    config = replace(TrackerConfig(), **dict(args.set))
    load_kernels()  # built (or found) before any timing
    if args.plots is not None:
        args.plots.mkdir(parents=True, exist_ok=True)
    rows = ["| half | sequence | frames | path (m) | ATE (cm) | % of path | rotation (deg) | lost | fps | end (s) | COLMAP |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    by_half: dict[str, list[dict]] = {}
    jobs = [(c.half, c.name, lambda c=c: open_case(c, args.frames, args.cache))
            for c in generated_cases(photo_folder(args.cache)) if c.half in args.halves]
    if "real" in args.halves:
        jobs += [("real", name, lambda s=stream: s) for name, stream in real_sequences()]
    jobs = [job for job in jobs if holds_a_word(job[1], args.only)]
    for half, name, stream_of in jobs:
        stream = stream_of()
        plot = args.plots / f"{half}-{len(by_half.get(half, [])):02d}.png" if args.plots is not None else None
        result = track(stream, config, plot)
        by_half.setdefault(half, []).append(result)
        peer = colmap_ate(stream) if args.colmap and half == "real" else "-"
        rows.append(f"| {half} | {name} | {result['frames']} | {result['length_m']:.2f} | {result['ate_cm']:.2f} | "
                    f"{result['percent']:.2f} | {result['rotation_deg']:.2f} | {result['lost']} | {result['fps']:.1f} | "
                    f"{result['end_s']:.1f} | {peer} |")
        print(rows[-1], flush=True)
    seconds = sum(r["frames"] / r["fps"] for results in by_half.values() for r in results)
    print(f"\nsettings {dict(args.set) or 'default'}; peak RSS "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; {seconds:.1f} s of tracking in all\n")
    print("\n".join(rows))
    print("\n| half | sequences | median % of path | worst % | worst rotation on the spot (deg) | not tracked | "
          "frames lost | median fps |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for half, results in by_half.items():
        print(summary(half, results))


if __name__ == "__main__":
    main()
