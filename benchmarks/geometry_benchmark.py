"""Dense geometry benchmark: AbsRel, fraction of pixels within 5 cm, coverage, normal angular error, normal coverage
(confident normals over the pixels with a ground-truth normal) and seconds per keyframe, for each backend and
alignment.

    .venv/bin/python benchmarks/geometry_benchmark.py [--frames 300] [--every 20] [--size 320 240] [--seeds 0 1 2]
        [--max-side 640]

Protocol: ground-truth poses and patch depths sampled from the ground-truth depth at 96 random pixels (a perfect
tracker, so that the dense stage is measured alone); multi-view stereo matches each keyframe against the frames 10
and 20 before and after it. Metrics are over each backend's confident pixels with valid ground truth. `--size`
renders the rooms at another size (the 7-Scenes frames are left out then); `--max-side` is the stereo's size limit
(`MVSConfig.max_side`).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from dataparsers.detect import open_stream
from dataparsers.synthetic.writer import generate_sequence
from nerfvo_method.dense.mvs import MVSConfig
from nerfvo_method.dense.normals import normals_from_depth
from nerfvo_method.dense.registry import dense_prior
from tracker.keyframe import Keyframe

REPO = Path(__file__).resolve().parents[1]
VARIANTS = [("mvs", "none"), ("mvs", "least-squares"), ("mvs", "gaussian"), ("sparse", "none"),
            ("ground-truth", "none")]


def evaluate(stream, every: int, mvs: MVSConfig = MVSConfig()):
    poses, K = stream.gt_poses(), stream.intrinsics.as_array()
    h, w = stream.intrinsics.height, stream.intrinsics.width

    def view(i):
        rng = np.random.default_rng(i)
        depth = stream.gt_depth(i)
        uv = np.stack([rng.uniform(4, w - 5, 96), rng.uniform(4, h - 5, 96)], 1)
        d = depth[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
        ok = d > 0
        return Keyframe(i, float(i), stream.image(i), K, poses[i], uv[ok], d[ok])

    results = {v: [] for v in VARIANTS}
    for k in range(20, len(stream) - 20, every):
        gt = stream.gt_depth(k)
        gt_normal, gt_normal_ok = normals_from_depth(gt, K)
        neighbours = [view(j) for j in (k - 20, k - 10, k + 10, k + 20)]
        for backend, alignment in VARIANTS:
            start = time.perf_counter()
            prior = dense_prior(backend, view(k), neighbours, gt_depth=gt, alignment=alignment, mvs=mvs)
            seconds = time.perf_counter() - start
            c = prior.depth_confidence & (gt > 0)
            err = np.abs(prior.depth[c] - gt[c])
            nc = prior.normal_confidence & gt_normal_ok
            cos = np.clip(np.sum(prior.normal[nc] * gt_normal[nc], -1), -1, 1)
            results[(backend, alignment)].append(
                (np.mean(err / gt[c]) if c.any() else np.nan, np.mean(err < 0.05) if c.any() else np.nan,
                 c.sum() / max((gt > 0).sum(), 1), np.degrees(np.arccos(cos)).mean() if nc.any() else np.nan,
                 nc.sum() / max(gt_normal_ok.sum(), 1), seconds)
            )
    return {v: np.nanmean(np.array(r), 0) for v, r in results.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--every", type=int, default=20)
    parser.add_argument("--cache", type=Path, default=REPO / "data" / "bench")
    parser.add_argument("--size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--max-side", type=int, default=MVSConfig.max_side)
    args = parser.parse_args()
    sequences = []
    width, height = args.size
    for seed in args.seeds:
        size = "" if (width, height) == (320, 240) else f"-{width}x{height}"
        root = args.cache / f"synthetic-seed{seed}-{args.frames}{size}"
        if not (root / "traj.txt").is_file():
            generate_sequence(root, args.frames, width, height, seed)
        sequences.append((f"synthetic seed {seed}{size}", open_stream(root)))
    sevenscenes = REPO.parent / "shared" / "data" / "7scenes-redkitchen-0000-0399"
    if sevenscenes.is_dir() and (width, height) == (320, 240):
        sequences.append(("7-Scenes redkitchen", open_stream(sevenscenes, resize=(320, 240))))
    print("| sequence | backend | alignment | AbsRel | within 5 cm | coverage | normal error (deg) | normal coverage "
          "| s / keyframe |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, stream in sequences:
        for (backend, alignment), row in evaluate(stream, args.every, MVSConfig(max_side=args.max_side)).items():
            absrel, within, coverage, angle, normal_coverage, seconds = row
            print(f"| {name} | {backend} | {alignment} | {absrel:.4f} | {within:.3f} | {coverage:.3f} | {angle:.1f} | "
                  f"{normal_coverage:.3f} | {seconds:.2f} |", flush=True)


if __name__ == "__main__":
    main()
