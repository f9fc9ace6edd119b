"""Whose poses give the better NeRF, and why: stock nerfacto (benchmarks/nerfacto_peer.py) trained on the same frames of
one generated room with four sets of poses, and the pose errors beside.

    .venv/bin/python benchmarks/nerfacto_poses.py [--seed 40] [--frames 150] [--iterations 500] [--runs 2]
        [--sets nerfvo aligned truth colmap] [--process-args="--orientation tracker"]
        [--data ../shared/data/7scenes-redkitchen-0000-0399 --stride 2 --resize 320 240]

The poses: nerfvo-process's (`--frames all`), the same carried into the ground truth's frame by their Sim(3)
alignment (the same trajectory in another world: what nerfstudio's orientation and scaling of each world does),
the ground truth, and one COLMAP run's (where it registers every frame), also carried into the truth's frame;
`--sets` picks among them. The world alone moves a training's PSNR by up to 1.6 dB (docs/evaluation.md): the sets
"in the truth's frame" compare the poses in one world. Each is trained
`--runs` times, with nerfstudio's seeds `--first-seed`, `--first-seed` + 1, ... for every set (a training is
reproducible, `benchmarks/nerfacto_train.py`; one seed's PSNR differs from another's by up to 1.7 dB); `--process-args`
passes further arguments to nerfvo-process. Pose errors after the Sim(3) alignment: per frame (median and maximum
position and rotation error) and between consecutive frames (RPE).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.process_benchmark import run_process, world_rotation  # noqa: E402
from dataparsers.detect import open_stream  # noqa: E402
from dataparsers.synthetic.writer import generate_sequence  # noqa: E402
from tracker.trajectory_error import ate, rotation_angles_deg, rotation_rms_deg  # noqa: E402


def pose_errors(estimate: np.ndarray, gt: np.ndarray) -> str:
    """'position median / max (mm), rotation median / max (deg), RPE translation (mm) / rotation (deg)' of
    world_from_cam (N, 4, 4) against the truth, after the Sim(3) alignment and the best-fitting world rotation."""
    aligned = ate(estimate, gt).alignment.poses(estimate)
    position = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1) * 1000
    rotation = rotation_angles_deg(world_rotation(aligned, gt) @ aligned[:, :3, :3], gt[:, :3, :3])
    step = np.linalg.inv(np.linalg.inv(gt[:-1]) @ gt[1:]) @ (np.linalg.inv(aligned[:-1]) @ aligned[1:])
    rpe_t = np.sqrt((np.linalg.norm(step[:, :3, 3], axis=1) ** 2).mean()) * 1000
    rpe_r = rotation_rms_deg(step[:, :3, :3], np.broadcast_to(np.eye(3), step[:, :3, :3].shape))
    return (f"{np.median(position):.1f} / {position.max():.1f} | {np.median(rotation):.3f} / {rotation.max():.3f} | "
            f"{rpe_t:.2f} / {rpe_r:.3f}")


SETS = {"nerfvo": "nerfvo", "aligned": "nerfvo, in the truth's frame", "truth": "ground truth", "colmap": "COLMAP",
        "colmap-aligned": "COLMAP, in the truth's frame"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=40)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--runs", type=int, default=2, help="trainings on each set of poses, one seed each")
    parser.add_argument("--first-seed", type=int, default=42, help="nerfstudio's seed of the first training; the "
                        "next ones count up (every set is trained with the same seeds)")
    parser.add_argument("--cache", type=Path, default=REPO / "data" / "bench")
    parser.add_argument("--data", type=Path, default=None, help="a sequence with ground truth (e.g. the 7-Scenes "
                        "frames of ../shared/data) in place of the generated room of --seed")
    parser.add_argument("--stride", type=int, default=1, help="every N-th frame of --data")
    parser.add_argument("--resize", type=int, nargs=2, default=None, metavar=("W", "H"), help="--data read at W x H")
    parser.add_argument("--sets", nargs="+", default=list(SETS), choices=SETS, help="the sets of poses trained on")
    parser.add_argument("--process-args", default="", help="further arguments of nerfvo-process, one string")
    args = parser.parse_args()
    from benchmarks.colmap_peer import run_colmap
    from benchmarks.nerfacto_peer import train_and_score
    from nerfvo_method.dataset_export import DatasetFrame, write_dataset

    selection = {}
    if args.data is not None:
        root = args.data
        selection = {"stride": args.stride, **({"resize": tuple(args.resize)} if args.resize else {})}
    else:
        root = args.cache / f"synthetic-seed{args.seed}-{args.frames}"
        if not (root / "traj.txt").is_file():
            generate_sequence(root, args.frames, 320, 240, args.seed)
    stream = open_stream(root, **selection)
    gt, intr = stream.gt_poses(), stream.intrinsics
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)

        def dataset(name: str, poses: np.ndarray) -> Path:
            frames = (DatasetFrame(i, stream.records[i].timestamp, poses[i], stream.image(i))
                      for i in range(len(stream)))
            return write_dataset(work / name, (intr.fx, intr.fy, intr.cx, intr.cy), frames, []).parent

        _, registered, ours = run_process(root, selection, 0, work, tuple(args.process_args.split()))
        if not registered.all():
            raise SystemExit(f"nerfvo-process registered {registered.sum()} of {len(stream)} frames")
        named = {"nerfvo": ours, "aligned": ate(ours, gt).alignment.poses(ours), "truth": gt}
        if {"colmap", "colmap-aligned"} & set(args.sets):
            colmap_registered, colmap_poses, _ = run_colmap(stream)
            if colmap_registered.all():
                named["colmap"] = colmap_poses
                named["colmap-aligned"] = ate(colmap_poses, gt).alignment.poses(colmap_poses)
        sets = [(SETS[key] + (f" ({args.process_args})" if key == "nerfvo" and args.process_args else ""), named[key],
                 work / "nerfvo-dataset" if key == "nerfvo" else None, args.runs)
                for key in args.sets if key in named]
        print("| poses | position error median / max (mm) | rotation median / max (deg) | RPE (mm / deg) "
              "| nerfacto PSNR / SSIM, one training a seed | mean PSNR |\n| --- | --- | --- | --- | --- | --- |")
        for number, (name, poses, data, runs) in enumerate(sets):
            data = data or dataset(f"set{number}", poses)
            scores = [train_and_score(data, args.iterations, work / f"nerfacto-{number}-{run}", seed=seed)
                      for run, seed in enumerate(range(args.first_seed, args.first_seed + runs))]
            cells = ", ".join(f"{s['psnr']:.2f} / {s['ssim']:.3f}" for s in scores)
            cells += f" | {np.mean([s['psnr'] for s in scores]):.2f}"
            errors = pose_errors(poses, gt) if name != "ground truth" else "0 | 0 | 0"
            print(f"| {name} | {errors} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
