"""The paper-style table: nerfvo, its ablations and a nerfacto upper bound on the same frames, each trained with
`ns-train nerfvo` and scored with `nerfvo-eval`; the mean of N runs (training seeds) with their spread.

    .venv/bin/python benchmarks/nerfvo_benchmark.py [--sequences synthetic-seed0 ...] [--variants nerfvo sparse ...]
        [--runs 1] [--iterations 1000] [--eval-frames 125] [--out outputs/benchmark] [--table-only]

Sequences: `synthetic-seedN` (generated 300-frame rooms, cached in data/bench) and `7scenes` (the frames in
../shared/data, 320x240), or a path. Variants (see VARIANTS): the defaults, no dense depth (patch depths only), no
normal loss, each depth alignment, ground-truth depth priors instead of stereo; and the peers: nerfacto on
ground-truth poses without NeRF-VO's losses (an upper bound), and COLMAP + nerfacto (COLMAP's trajectory of the same
frames, run once per sequence and cached under OUT/colmap, then nerfacto on its registered frames at its poses:
`--pose-source file`; needs pycolmap, `.venv/bin/pip install -e '.[bench]'`). For the peers the "ATE track" column
is the ATE of the poses they were given (ground truth: 0; COLMAP: COLMAP's).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Optional

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks.colmap_peer

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PARSER = "--pipeline.datamanager.dataparser."
DENSE = "--pipeline.datamanager.dense."

VARIANTS = {
    "nerfvo": [],
    "no-dense-depth": [DENSE + "backend", "sparse"],
    "no-normals": ["--pipeline.model.normal-loss-mult", "0"],
    "align-none": [DENSE + "alignment", "none"],
    "align-min-max": [DENSE + "alignment", "min-max"],
    "align-least-squares": [DENSE + "alignment", "least-squares"],
    "align-gaussian": [DENSE + "alignment", "gaussian"],
    "align-gaussian-relaxed": [DENSE + "alignment", "gaussian-relaxed"],
    "gt-depth-prior": [DENSE + "backend", "ground-truth"],
    "nerfacto-gt-poses": [PARSER + "pose-source", "ground-truth", DENSE + "backend", "none",
                          "--pipeline.model.depth-loss-mult", "0", "--pipeline.model.normal-loss-mult", "0"],
    "colmap-nerfacto": [PARSER + "pose-source", "file", DENSE + "backend", "none",
                        "--pipeline.model.depth-loss-mult", "0", "--pipeline.model.normal-loss-mult", "0"],
}

COLUMNS = [  # (header, path into metrics.json, scale, format)
    ("ATE track (cm)", ("ate", "tracking_all", "rmse"), 100, ".2f"),
    ("ATE refined (cm)", ("ate", "refined_all", "rmse"), 100, ".2f"),
    ("PSNR", ("novel_views", "psnr"), 1, ".2f"),
    ("SSIM", ("novel_views", "ssim"), 1, ".3f"),
    ("Acc. (cm)", ("geometry", "accuracy_cm"), 1, ".2f"),
    ("Comp. (cm)", ("geometry", "completion_cm"), 1, ".2f"),
    ("F1", ("geometry", "f1"), 1, ".3f"),
    ("it/s", ("runtime", "mapping_iterations_per_second"), 1, ".2f"),
]


def resolve_sequence(name: str, cache: Path) -> Path:
    if name.startswith("synthetic-seed"):
        from dataparsers.synthetic.writer import generate_sequence

        seed = int(name.removeprefix("synthetic-seed"))
        root = cache / f"{name}-300"
        if not (root / "traj.txt").is_file():
            generate_sequence(root, 300, 320, 240, seed)
        return root
    if name == "7scenes":
        return REPO.parent / "shared" / "data" / "7scenes-redkitchen-0000-0399"
    return Path(name)


def frame_size(data: Path):
    """The (width, height) the benchmark reads a sequence at (7-Scenes at 320x240, as the paper), or None."""
    return (320, 240) if data.name.startswith("7scenes") else None


def colmap_trajectory(data: Path, out: Path) -> Path:
    """COLMAP's trajectory of the frames nerfvo reads (TUM, registered frames only), cached in OUT/colmap."""
    path = out / "colmap" / f"{data.name}.txt"
    if not path.is_file():
        from benchmarks.colmap_peer import run_colmap
        from dataparsers.detect import open_stream
        from tracker.trajectory_io import write_tum

        stream = open_stream(data, resize=frame_size(data))
        print(f"{data.name}: running COLMAP on {len(stream)} frames", flush=True)
        registered, poses, seconds = run_colmap(stream)
        write_tum(path, stream.timestamps[registered], poses[registered])
        path.with_suffix(".json").write_text(json.dumps(
            {"frames": len(stream), "registered": int(registered.sum()), "seconds": seconds}))
    info = json.loads(path.with_suffix(".json").read_text())
    print(f"{data.name}: COLMAP registered {info['registered']}/{info['frames']} frames in {info['seconds']:.0f} s",
          flush=True)
    return path


def train_command(data: Path, name: str, run_root: Path, iterations: int, seed: int, extra: list[str]) -> list[str]:
    """The benchmark's `ns-train nerfvo` call: a run named `name` under `run_root` (timestamp 'run'), no evaluation
    during training, the sequence at the benchmark's frame size; `extra` appended."""
    size = frame_size(data)
    return [str(BIN / "ns-train"), "nerfvo", "--data", str(data), "--output-dir", str(run_root),
            "--experiment-name", name, "--timestamp", "run", "--max-num-iterations", str(iterations),
            "--vis", "tensorboard", "--machine.seed", str(seed), "--steps-per-eval-image", "1000000",
            "--steps-per-eval-batch", "1000000", "--steps-per-eval-all-images", "1000000",
            "--logging.local-writer.max-log-size", "0",
            *([PARSER + "resize", *map(str, size)] if size is not None else []), *extra]


def run_one(data: Path, variant: str, seed: int, args, out: Path) -> dict:
    name = run_name(data, variant, seed)
    extra = list(VARIANTS[variant])
    if variant == "colmap-nerfacto":
        extra += [PARSER + "poses-file", str(colmap_trajectory(data, out))]
    train = train_command(data, name, out / "runs", args.iterations, seed, extra)
    run_dir = run_directory(data, variant, seed, out)
    if not (run_dir / "metrics" / "metrics.json").is_file():
        result = subprocess.run(train, capture_output=True, text=True)
        if result.returncode != 0:
            raise SystemExit(f"{name}: ns-train failed:\n{result.stderr[-2000:]}")
        evaluate = [str(BIN / "nerfvo-eval"), "--load-config", str(run_dir / "config.yml"), "--output-dir",
                    str(run_dir / "metrics"), "--options.num-frames", str(args.eval_frames)]
        result = subprocess.run(evaluate, capture_output=True, text=True)
        if result.returncode != 0:
            raise SystemExit(f"{name}: nerfvo-eval failed:\n{result.stderr[-2000:]}")
    return json.loads((run_dir / "metrics" / "metrics.json").read_text())


def run_name(data: Path, variant: str, seed: int) -> str:
    return f"{data.name}-{variant}-s{seed}"


def run_directory(data: Path, variant: str, seed: int, out: Path) -> Path:
    """Where `ns-train` writes the run (under OUT/runs)."""
    return out / "runs" / run_name(data, variant, seed) / "nerfvo" / "run"


def finished_run(data: Path, variant: str, seed: int, out: Path) -> Optional[dict]:
    """The metrics of a run already in OUT, or None."""
    path = run_directory(data, variant, seed, out) / "metrics" / "metrics.json"
    return json.loads(path.read_text()) if path.is_file() else None


def value(metrics: dict, path) -> float:
    for key in path:
        if not isinstance(metrics, dict) or metrics.get(key) is None:
            return float("nan")
        metrics = metrics[key]
    return float(metrics)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=["synthetic-seed0", "synthetic-seed1", "synthetic-seed2"])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--eval-frames", type=int, default=125)
    parser.add_argument("--cache", type=Path, default=REPO / "data" / "bench")
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "benchmark")
    parser.add_argument("--table-only", action="store_true",
                        help="print the table of the runs already in OUT, running nothing (missing runs left out)")
    args = parser.parse_args()
    header = "| sequence | variant | runs | " + " | ".join(c[0] for c in COLUMNS) + " |"
    rows = [header, "| " + " | ".join(["---"] * (3 + len(COLUMNS))) + " |"]
    views: set[int] = set()
    for sequence in args.sequences:
        data = resolve_sequence(sequence, args.cache)
        for variant in args.variants:
            if args.table_only:
                runs = [m for m in (finished_run(data, variant, 42 + k, args.out) for k in range(args.runs)) if m]
                if not runs:
                    continue
            else:
                runs = [run_one(data, variant, 42 + k, args, args.out) for k in range(args.runs)]
            views.update(int(v) for v in (value(m, ("novel_views", "frames")) for m in runs) if np.isfinite(v))
            cells = []
            for _, path, scale, fmt in COLUMNS:
                v = np.array([value(m, path) * scale for m in runs])
                if np.isnan(v).all():
                    cells.append("n/a")
                elif len(v) > 1:
                    cells.append(f"{np.nanmean(v):{fmt}} ± {np.nanstd(v):{fmt}}")
                else:
                    cells.append(f"{v[0]:{fmt}}")
            rows.append(f"| {sequence} | {variant} | {len(runs)} | " + " | ".join(cells) + " |")
            print(rows[-1], flush=True)
    if args.table_only:  # what the runs in OUT were made with
        print(f"\nevaluation views per run: {sorted(views) or '-'}\n")
    else:
        print(f"\n{args.iterations} mapping iterations, {args.eval_frames} evaluation views per run\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
