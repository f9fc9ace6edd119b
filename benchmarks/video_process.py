"""nerfvo-process on a phone-sized video: the 7-Scenes frames of ../shared/data, every second one, upscaled to
1920x1440 and encoded as H.264 (PyAV) with a calib.txt in its folder, so that the command reads what a user's video
gives (large frames, decoded one at a time) on real footage with ground truth. Prints the wall time, the peak
resident memory (the command's processes together, and the largest of them), the frames and keyframes written, the
size of the dataset's image folders, and the ATE and rotation error of the written poses.

    .venv/bin/python benchmarks/video_process.py [--frames 200] [--size 1920 1440] [--runs 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.process_benchmark import run_process, score  # noqa: E402
from benchmarks.tree_memory import ChildMemory  # noqa: E402
from dataparsers.detect import open_stream  # noqa: E402

KITCHEN = REPO.parent / "shared" / "data" / "7scenes-redkitchen-0000-0399"


def write_video(stream, size: tuple[int, int], path: Path, rate: int = 15) -> Path:
    """`stream`'s frames resized to `size` as an H.264 video at `rate` frames a second, and the calib.txt beside it
    (the intrinsics scaled with the frames, pixel centres at integers)."""
    import av
    import cv2

    with av.open(str(path), "w") as video:
        out = video.add_stream("h264", rate=rate)
        out.width, out.height, out.pix_fmt = size[0], size[1], "yuv420p"
        for i in range(len(stream)):
            frame = cv2.resize(stream.image(i), size, interpolation=cv2.INTER_CUBIC)
            for packet in out.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                video.mux(packet)
        for packet in out.encode():
            video.mux(packet)
    camera = stream.intrinsics.resized(*size)
    (path.parent / "calib.txt").write_text(f"{camera.fx} {camera.fy} {camera.cx} {camera.cy}\n")
    return path


def folder_mb(folder: Path) -> float:
    return sum(p.stat().st_size for p in folder.glob("*") if p.is_file()) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200, help="frames of the video (every second 7-Scenes frame)")
    parser.add_argument("--size", type=int, nargs=2, default=(1920, 1440), metavar=("W", "H"))
    parser.add_argument("--runs", type=int, default=1)
    args = parser.parse_args()
    if not KITCHEN.is_dir():
        raise SystemExit(f"{KITCHEN} is absent (the shared data is not beside this checkout)")
    stream = open_stream(KITCHEN, stride=2, end=2 * args.frames)
    gt = stream.gt_poses()
    print("| video | frames | run | nerfvo-process s | peak MiB, all / largest process | written | keyframes "
          "| images/ images_2/ images_4/ (MB) | ATE (cm), rotation (deg) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)
        (work / "video").mkdir()
        video = write_video(stream, tuple(args.size), work / "video" / "kitchen.mp4")
        for run in range(args.runs):
            with ChildMemory() as memory:
                seconds, registered, poses = run_process(video, {}, 0, work)
            out = work / "nerfvo-dataset"
            keyframes = len(list((out / "nerfvo" / "keyframes").glob("*.npz")))
            sizes = " / ".join(f"{folder_mb(out / f):.0f}" for f in ("images", "images_2", "images_4"))
            print(f"| {args.size[0]}x{args.size[1]} H.264 | {len(stream)} | {run + 1} | {seconds:.1f} "
                  f"| {memory.peak_mib:.0f} / {memory.peak_largest_mib:.0f} "
                  f"| {registered.sum()}/{len(registered)} | {keyframes} | {sizes} "
                  f"| {score(gt, registered, np.asarray(poses))} |", flush=True)


if __name__ == "__main__":
    main()
