"""The joint pose optimisation on its own: a sequence's keyframes at their ground-truth poses moved by a known random
perturbation (the first keyframe, the gauge, left exact), trained with `ns-train nerfvo --pose-source file` (no dense
prior: the stereo prior needs the tracker's patches), and the ATE (Sim(3), keyframes) of the perturbed poses and of
the refined ones (`trajectory_refined.txt`) against the ground truth.

    .venv/bin/python benchmarks/pose_refinement.py [--sequences synthetic-seed0 ...] [--sigma-m 0.01]
        [--sigma-deg 0.2] [--every 12] [--runs 1] [--iterations 1000] [--out outputs/pose_refinement]
        [any further ns-train arguments, e.g. --pipeline.model.camera-optimizer.trans-l2-penalty 0 (no pull)]

Further arguments go to every `ns-train` call (and into the run names' hash, so that runs with different settings
do not share a folder).
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.nerfvo_benchmark import DENSE, PARSER, REPO, frame_size, resolve_sequence, train_command  # noqa: E402


def perturbed_keyframes(gt_world_from_cam: np.ndarray, every: int, sigma_m: float, sigma_deg: float,
                        seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(K,) frame positions (every `every`-th frame with a finite pose) and (K, 4, 4) their ground-truth
    camera-to-world moved by N(0, sigma_m) per axis and a rotation of N(0, sigma_deg) degrees per axis; the first is
    left exact."""
    from scipy.spatial.transform import Rotation

    finite = np.flatnonzero(np.all(np.isfinite(gt_world_from_cam.reshape(len(gt_world_from_cam), -1)), axis=1))
    frames = finite[::every]
    rng = np.random.default_rng(seed)
    poses = gt_world_from_cam[frames].copy()
    for k in range(1, len(poses)):
        poses[k, :3, 3] += sigma_m * rng.standard_normal(3)
        rotation = Rotation.from_rotvec(np.radians(sigma_deg) * rng.standard_normal(3)).as_matrix()
        poses[k, :3, :3] = rotation @ poses[k, :3, :3]
    return frames, poses


def run_one(data: Path, seed: int, args, extra: list[str]) -> tuple[float, float, int]:
    """(ATE of the perturbed keyframes, ATE of the refined ones, keyframes), in metres."""
    from dataparsers.detect import open_stream
    from tracker.trajectory_error import ate
    from tracker.trajectory_io import read_tum, write_tum

    stream = open_stream(data, resize=frame_size(data))
    gt = stream.gt_poses()
    frames, poses = perturbed_keyframes(gt, args.every, args.sigma_m, args.sigma_deg, seed)
    tag = hashlib.sha1(" ".join([str(args.sigma_m), str(args.sigma_deg), str(args.every), str(args.iterations),
                                 *extra]).encode()).hexdigest()[:8]
    name = f"{data.name}-{tag}-s{seed}"
    args.out.mkdir(parents=True, exist_ok=True)
    start = args.out / f"{name}.txt"
    write_tum(start, stream.timestamps[frames], poses)
    run_dir = args.out / "runs" / name / "nerfvo" / "run"
    if not (run_dir / "trajectory_refined.txt").is_file():
        train = train_command(data, name, args.out / "runs", args.iterations, seed,
                              [PARSER + "pose-source", "file", PARSER + "poses-file", str(start),
                               DENSE + "backend", "none", *extra])
        result = subprocess.run(train, capture_output=True, text=True)
        if result.returncode != 0:
            raise SystemExit(f"{name}: ns-train failed:\n{result.stderr[-2000:]}")
    timestamps, refined = read_tum(run_dir / "trajectory_refined.txt")
    rows = np.searchsorted(stream.timestamps, timestamps)
    if not np.array_equal(rows, frames):
        raise SystemExit(f"{run_dir}: trajectory_refined.txt has other frames than {start}")
    return ate(poses, gt[frames]).rmse, ate(refined, gt[frames]).rmse, len(frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=["synthetic-seed0", "synthetic-seed1", "synthetic-seed2"])
    parser.add_argument("--sigma-m", type=float, default=0.01, help="translation noise per axis (the data's units)")
    parser.add_argument("--sigma-deg", type=float, default=0.2, help="rotation noise per axis (degrees)")
    parser.add_argument("--every", type=int, default=12, help="every n-th frame is a keyframe")
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--cache", type=Path, default=REPO / "data" / "bench")
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "pose_refinement")
    args, extra = parser.parse_known_args()
    rows = ["| sequence | keyframes | run | ATE perturbed (cm) | ATE refined (cm) | refined / perturbed |",
            "| --- | --- | --- | --- | --- | --- |"]
    for sequence in args.sequences:
        data = resolve_sequence(sequence, args.cache)
        for k in range(args.runs):
            before, after, count = run_one(data, 42 + k, args, extra)
            rows.append(f"| {sequence} | {count} | {42 + k} | {100 * before:.2f} | {100 * after:.2f} | "
                        f"{after / before:.3f} |")
            print(rows[-1], flush=True)
    print(f"\n{args.iterations} mapping iterations; noise {args.sigma_m} m and {args.sigma_deg} deg per axis"
          + (f"; ns-train {' '.join(extra)}" if extra else "") + "\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
