"""nerfvo-process against COLMAP (the existing peer: SIFT, sequential matching, incremental mapping) on the same frames:
wall time, frames registered (given a pose), and the ATE and the rotation error (RMS angle after the best-fitting world
rotation) of the registered frames.

    .venv/bin/python benchmarks/process_benchmark.py [--frames 150] [--seeds 40 41] [--colmap-runs 2] [--refine 0]
        [--nerf-iterations N]

With --nerf-iterations N, stock nerfacto trains N iterations on each system's dataset (benchmarks/nerfacto_peer.py)
and ns-eval scores it on nerfstudio's held-out frames. The generated sequences are `nerfvo-synth` rooms (seeds outside the tuning ones), cached in data/bench; the 7-Scenes
frames of ../shared/data are taken at every second frame (200 frames). nerfvo-process's time is the whole command:
tracking, the dense priors, the optional mapping and the dataset's writing; COLMAP's is its reconstruction alone
(the image writing not counted). COLMAP runs --colmap-runs times per sequence: its result varies between runs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dataparsers.detect import open_stream  # noqa: E402
from dataparsers.synthetic.writer import generate_sequence  # noqa: E402
from tracker.trajectory_error import ate, rotation_rms_deg  # noqa: E402


def sequences(frames: int, seeds: list[int], cache: Path, real: bool = True):
    for seed in seeds:
        root = cache / f"synthetic-seed{seed}-{frames}"
        if not (root / "traj.txt").is_file():
            generate_sequence(root, frames, 320, 240, seed)
        yield f"synthetic seed {seed} ({frames} frames)", root, {}
    sevenscenes = REPO.parent / "shared" / "data" / "7scenes-redkitchen-0000-0399"
    if real and sevenscenes.is_dir():
        yield "7-Scenes redkitchen 0-399, stride 2", sevenscenes, {"resize": (320, 240), "stride": 2}


def run_process(root: Path, selection: dict, refine: int, work: Path, extra: tuple[str, ...] = ()
                ) -> tuple[float, np.ndarray, np.ndarray]:
    """(seconds, (N,) registered, (N, 4, 4) world_from_cam in OpenCV axes) of the command `nerfvo-process --frames
    all` (with the further arguments `extra`), timed as a whole (start-up included)."""
    from nerfvo_method.conventions import nerfstudio_to_opencv

    out = work / "nerfvo-dataset"
    shutil.rmtree(out, ignore_errors=True)
    command = [str(Path(sys.executable).parent / "nerfvo-process"), str(root), str(out), "--frames", "all",
               "--refine", str(refine), *extra]
    if "stride" in selection:
        command += ["--stride", str(selection["stride"])]
    if "resize" in selection:
        command += ["--resize", *map(str, selection["resize"])]
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if result.returncode != 0:
        raise RuntimeError(f"nerfvo-process failed on {root}: {result.stderr[-2000:]}")
    count = len(open_stream(root, **selection))
    poses = np.full((count, 4, 4), np.nan)
    for frame in json.loads((out / "transforms.json").read_text())["frames"]:
        position = int(Path(frame["file_path"]).stem.split("_")[-1])
        poses[position] = nerfstudio_to_opencv(np.array(frame["transform_matrix"]))
    return seconds, np.isfinite(poses.reshape(count, -1)).all(1), poses


def colmap_dataset(stream, registered: np.ndarray, poses: np.ndarray, out: Path) -> Path:
    """COLMAP's registered frames as a nerfstudio dataset, written as nerfvo-process writes its own (the same image
    format: both NeRFs are scored on the same images)."""
    from nerfvo_method.dataset_export import DatasetFrame, write_dataset
    from nerfvo_method.dataset_images import image_suffix

    intr = stream.intrinsics
    frames = (DatasetFrame(i, stream.records[i].timestamp, poses[i], stream.image(i))
              for i in np.flatnonzero(registered))
    return write_dataset(out, (intr.fx, intr.fy, intr.cx, intr.cy), frames, [], suffix=image_suffix(stream))


def world_rotation(estimate: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(3, 3) the one world rotation (gt world <- estimate world) that fits the camera rotations of world_from_cam
    estimate and gt (N, 4, 4) best (the chordal mean, by SVD): no frame is the reference."""
    fit = np.einsum("nij,nkj->ik", gt[:, :3, :3], estimate[:, :3, :3])  # sum of R_gt R_est^T
    u, _, vt = np.linalg.svd(fit)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def rotation_rmse_deg(estimate: np.ndarray, gt: np.ndarray) -> float:
    """RMS angle (degrees) between each estimated and true camera rotation after `world_rotation`, so that one badly
    placed frame counts once."""
    return rotation_rms_deg(world_rotation(estimate, gt) @ estimate[:, :3, :3], gt[:, :3, :3])


def score(gt: np.ndarray, registered: np.ndarray, poses: np.ndarray) -> str:
    """'ATE (cm), rotation error (degrees)' over the frames registered and with ground truth."""
    ok = registered & np.isfinite(gt.reshape(len(gt), -1)).all(1)
    if ok.sum() < 3:
        return "failed"
    return f"{ate(poses[ok], gt[ok]).rmse * 100:.2f}, {rotation_rmse_deg(poses[ok], gt[ok]):.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--seeds", type=int, nargs="*", default=[40, 41])
    parser.add_argument("--colmap-runs", type=int, default=2)
    parser.add_argument("--refine", type=int, default=0, help="nerfvo-process --refine")
    parser.add_argument("--nerf-iterations", type=int, default=0,
                        help="also train stock nerfacto on each system's poses (the first COLMAP run's) this long")
    parser.add_argument("--no-real", action="store_true", help="the generated sequences only")
    parser.add_argument("--cache", type=Path, default=REPO / "data" / "bench")
    args = parser.parse_args()
    from benchmarks.colmap_peer import run_colmap

    header = ("| sequence | frames | nerfvo-process s | registered | ATE (cm), rotation (deg) | COLMAP s | registered "
              "| ATE (cm), rotation (deg) |")
    if args.nerf_iterations:
        header += " nerfacto PSNR / SSIM on nerfvo's poses | on COLMAP's |"
    rows = [header, "|" + " --- |" * (header.count("|") - 1)]
    for name, root, selection in sequences(args.frames, args.seeds, args.cache, not args.no_real):
        stream = open_stream(root, **selection)
        gt = stream.gt_poses()
        with tempfile.TemporaryDirectory() as work:
            work = Path(work)
            seconds, registered, poses = run_process(root, selection, args.refine, work)
            ours = f"{seconds:.0f} | {registered.sum()}/{len(stream)} | {score(gt, registered, poses)}"
            peers = [run_colmap(stream) for _ in range(args.colmap_runs)]
            theirs = " | ".join(" / ".join(cells) for cells in zip(*[
                (f"{s:.0f}", f"{r.sum()}", score(gt, r, p)) for r, p, s in peers]))
            row = f"| {name} | {len(stream)} | {ours} | {theirs} |"
            if args.nerf_iterations:
                from benchmarks.nerfacto_peer import train_and_score

                cells = []
                colmap_registered, colmap_poses = peers[0][:2]
                datasets = [("nerfvo", work / "nerfvo-dataset")]
                if colmap_registered.sum() >= 3:
                    datasets.append(("colmap", colmap_dataset(stream, colmap_registered, colmap_poses,
                                                              work / "colmap").parent))
                for system, dataset in datasets:
                    try:
                        scores = train_and_score(dataset, args.nerf_iterations, work / f"nerfacto-{system}")
                        cells.append(f"{scores['psnr']:.2f} / {scores['ssim']:.3f}")
                    except RuntimeError as err:  # e.g. too few frames for nerfstudio's evaluation split
                        print(err, file=sys.stderr)
                        cells.append("nerfacto failed")
                cells += ["COLMAP failed"] * (2 - len(cells))
                row += " " + " | ".join(cells) + " |"
        rows.append(row)
        print(rows[-1], flush=True)
    print("\n".join(rows))


if __name__ == "__main__":
    main()
