"""The joint pose optimisation on a finished run's own keyframes, deterministically: a streamed run's keyframe files
(images, priors, the tracker's final poses) are copied into a fresh folder, `ns-train nerfvo` trains on them in
replay (every keyframe present and out of the tracker's window from the first iteration), and the ATE (Sim(3)) of
its `trajectory_refined.txt` is printed beside that of the run's `trajectory_tracking.txt`, over every frame and
over the keyframes.

A streamed run's refined trajectory varies from run to run (keyframes reach the mapper at different iterations);
this one does not (the same figures to the bit when repeated), so mapper settings can be told apart on it. It
measures the mapper from the tracker's actual errors but not the streaming schedule.

With `--start ground-truth` the keyframes (and every frame the refined trajectory places on them) start at the
sequence's ground truth carried into the tracker's world (by the Sim(3) that aligns the tracking trajectory to it,
the first frame kept where the tracker has it), with the run's own images and priors: the refined ATE is then how far
the map's own pose estimate moves off the exact poses, its precision, and the tracking column is 0.

The last two columns split each trajectory's aligned error over every frame by time scale (`--split-sigma` frames,
`nerfvo_method.eval.error_split`): a smooth part (drift) and the rest (jitter), each an RMS in cm.

    .venv/bin/python benchmarks/replay_refinement.py RUN_DIR [RUN_DIR ...] [--iterations 2000] [--seed 42]
        [--start tracking|ground-truth] [--out outputs/replay_refinement] [any further ns-train arguments]

RUN_DIR is a finished run's folder (beside its config.yml), e.g. `outputs/bench16/runs/<name>/nerfvo/run`; its
sequence is read from its config.yml. Further arguments go to every `ns-train` call (and into the output folder's
name).
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.nerfvo_benchmark import PARSER, REPO, train_command  # noqa: E402

FILES = ("keyframes", "keyframes.txt", "keyframes_index.txt", "scene_transform.json", "trajectory_tracking.txt", "runtime_tracking.json")


def sequence_of(run_dir: Path) -> Path:
    """The sequence folder a run was trained on, from its config.yml."""
    config = yaml.load((run_dir / "config.yml").read_text(), Loader=yaml.Loader)
    return Path(config.pipeline.datamanager.dataparser.data)


def ground_truth_in_tracker_world(tracked_world_from_cam: np.ndarray, gt_world_from_cam: np.ndarray) -> np.ndarray:
    """(N, 4, 4) the ground truth of the N tracked frames in the tracker's world and scale: carried by the inverse of
    the Sim(3) that aligns the tracked positions to it, then moved rigidly so that the first frame sits where the
    tracker has it (the mapper's gauge)."""
    from tracker.trajectory_error import umeyama

    gt_in_tracker = umeyama(tracked_world_from_cam[:, :3, 3], gt_world_from_cam[:, :3, 3]).inverse().poses(
        gt_world_from_cam)
    return tracked_world_from_cam[0] @ np.linalg.inv(gt_in_tracker[0]) @ gt_in_tracker


def start_at_ground_truth(source: Path, stream) -> None:
    """Rewrites a copied run's keyframe table and tracking trajectory with the ground truth (above)."""
    from nerfvo_method.frontend.keyframe_files import read_pose_table, write_pose_table
    from tracker.trajectory_io import read_tum, write_tum

    timestamps, tracked = read_tum(source / "trajectory_tracking.txt")
    exact = ground_truth_in_tracker_world(tracked, stream.gt_poses()[np.searchsorted(stream.timestamps, timestamps)])
    frames, key_timestamps, _ = read_pose_table(source / "keyframes.txt")
    write_pose_table(source / "keyframes.txt", frames, key_timestamps,
                     exact[np.searchsorted(timestamps, key_timestamps)])
    write_tum(source / "trajectory_tracking.txt", timestamps, exact)


def run_one(run_dir: Path, args, extra: list[str]) -> dict:
    from dataparsers.detect import open_stream
    from nerfvo_method.eval.error_split import split_position_error
    from nerfvo_method.eval.run import trajectory_scores
    from nerfvo_method.frontend.keyframe_files import read_pose_table
    from tracker.trajectory_io import read_tum

    for name in FILES:
        if not (run_dir / name).exists():
            raise SystemExit(f"{run_dir / name}: missing (RUN_DIR must be a finished nerfvo run's folder)")
    data = sequence_of(run_dir)
    stream = open_stream(data)
    if args.start == "ground-truth" and not stream.has_gt_poses:
        raise SystemExit(f"{data}: no ground-truth poses to start from")
    tag = hashlib.sha1(" ".join([str(run_dir.resolve()), str(args.iterations), str(args.seed),
                                 *(["start=ground-truth"] if args.start == "ground-truth" else []), *extra])
                       .encode()).hexdigest()[:8]
    work = args.out / f"{data.name}-{tag}"
    source = work / "keyframes_in"
    replay = work / "runs" / "replay" / "nerfvo" / "run"
    if not (replay / "trajectory_refined.txt").is_file():
        shutil.rmtree(work, ignore_errors=True)
        source.mkdir(parents=True)
        for name in FILES:
            (shutil.copytree if (run_dir / name).is_dir() else shutil.copy2)(run_dir / name, source / name)
        if args.start == "ground-truth":
            start_at_ground_truth(source, stream)
        train = train_command(data, "replay", work / "runs", args.iterations, args.seed,
                              [PARSER + "run-dir", str(source), *extra])
        result = subprocess.run(train, capture_output=True, text=True)
        if result.returncode != 0:
            raise SystemExit(f"{run_dir}: ns-train failed:\n{result.stderr[-2000:]}")
    t_track, tracking = read_tum(source / "trajectory_tracking.txt")
    t_refined, refined = read_tum(replay / "trajectory_refined.txt")
    keyframes, _, _ = read_pose_table(run_dir / "keyframes.txt")
    if not np.array_equal(t_track, t_refined):
        raise SystemExit(f"{replay / 'trajectory_refined.txt'}: other frames than "
                         f"{run_dir / 'trajectory_tracking.txt'}")
    frames = np.searchsorted(stream.timestamps, t_track)
    rows = np.flatnonzero(np.isin(frames, keyframes))
    gt = stream.gt_poses()[frames]
    scores = trajectory_scores(gt, tracking, refined, rows, refined[rows])
    split = {}
    if np.isfinite(gt).all():  # the split low-passes the error over consecutive frames: every frame needs its pose
        for name, trajectory in (("tracking", tracking), ("refined", refined)):
            parts = split_position_error(trajectory, gt, args.split_sigma)
            split |= {f"{name}_smooth": 100 * parts.smooth, f"{name}_rest": 100 * parts.rest}
    return {"sequence": data.name, "keyframes": len(rows),
            **{name: 100 * score.rmse for name, score in scores.items()}, **split}


def _split(result: dict, name: str) -> str:
    if f"{name}_smooth" not in result:
        return "-"
    return f"{result[f'{name}_smooth']:.3f} / {result[f'{name}_rest']:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--iterations", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=42, help="training seed (--machine.seed)")
    parser.add_argument("--start", choices=["tracking", "ground-truth"], default="tracking",
                        help="the keyframes' starting poses: the tracker's, or the ground truth in its world")
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "replay_refinement")
    parser.add_argument("--split-sigma", type=float, default=10.0,
                        help="frames: the Gaussian that splits each aligned error into a smooth part and the rest")
    args, extra = parser.parse_known_args()
    rows = ["| sequence | keyframes | ATE tracking (cm) | ATE refined (cm) | ratio | keyframes: tracking | refined "
            "| smooth / rest: tracking | refined |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for run_dir in args.runs:
        r = run_one(run_dir, args, extra)
        ratio = "-" if args.start == "ground-truth" else f"{r['refined_all'] / r['tracking_all']:.3f}"
        rows.append(f"| {r['sequence']} | {r['keyframes']} | {r['tracking_all']:.3f} | {r['refined_all']:.3f} | "
                    f"{ratio} | {r['tracking_keyframes']:.3f} | "
                    f"{r['refined_keyframes']:.3f} | {_split(r, 'tracking')} | {_split(r, 'refined')} |")
        print(rows[-1], flush=True)
    print(f"\n{args.iterations} mapping iterations in replay, seed {args.seed}"
          + (", from the ground-truth poses" if args.start == "ground-truth" else "")
          + (f"; ns-train {' '.join(extra)}" if extra else "") + "\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
