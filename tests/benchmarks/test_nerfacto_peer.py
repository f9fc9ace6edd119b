"""The nerfacto peer of the benchmarks is reproducible: the same seed and dataset give the same PSNR (stock
nerfacto's spawned ray sampler would not), another seed another."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmarks.nerfacto_peer import train_and_score  # noqa: E402
from dataparsers.detect import open_stream  # noqa: E402
from dataparsers.synthetic.writer import generate_sequence  # noqa: E402
from nerfvo_method.dataset_export import DatasetFrame, write_dataset  # noqa: E402


def test_the_same_seed_gives_the_same_nerf(tmp_path):
    stream = open_stream(generate_sequence(tmp_path / "room", 20, 80, 60, seed=3))
    gt, intr = stream.gt_poses(), stream.intrinsics
    frames = (DatasetFrame(i, stream.records[i].timestamp, gt[i], stream.image(i)) for i in range(len(stream)))
    dataset = write_dataset(tmp_path / "dataset", (intr.fx, intr.fy, intr.cx, intr.cy), frames, []).parent
    first, again, other = (train_and_score(dataset, 20, tmp_path / name, seed=seed)
                           for name, seed in (("first", 42), ("again", 42), ("other", 7)))
    assert first["psnr"] == again["psnr"]
    assert abs(first["ssim"] - again["ssim"]) < 1e-5  # (SSIM's convolutions sum in threads: the last digits vary)
    assert other["psnr"] != first["psnr"]
