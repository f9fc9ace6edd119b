"""Tracking memory against sequence length: the tracker's resident memory as a long sequence streams in.

    .venv/bin/python benchmarks/track_memory.py [--passes 3] [--every 100] [--global-iterations 10]

The 7-Scenes frames of ../shared/data are played forward, backward, forward ... (`--passes` times, the turn-round
frame not repeated), read one frame at a time as a camera would deliver them, so that only the tracker's own state
can grow. Prints the resident memory (RSS, MiB) every `--every` frames and its growth per 1000 frames after the
first pass (the buffers are preallocated; the trajectory itself grows by a pose and a timestamp a frame), then the
time and memory of `terminate()`. With `--global-iterations N` the whole-sequence bundle adjustment's archive grows
until it holds `global_frames` frames.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dataparsers.detect import open_stream  # noqa: E402
from tracker.config import TrackerConfig  # noqa: E402
from tracker.native_kernels import load_kernels  # noqa: E402
from tracker.run import tracker_for  # noqa: E402

KITCHEN = REPO.parent / "shared" / "data" / "7scenes-redkitchen-0000-0399"


def resident_mib() -> float:
    """The process's resident memory now (not its peak), MiB."""
    with open("/proc/self/statm") as statm:
        pages = int(statm.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def ping_pong(n: int, passes: int) -> list[int]:
    """Frame indices 0 .. n-1, then back to 0, ... for `passes` passes, each turn-round frame once."""
    order = list(range(n))
    for p in range(1, passes):
        order += list(range(n - 2, -1, -1)) if p % 2 else list(range(1, n))
    return order


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--every", type=int, default=100)
    parser.add_argument("--global-iterations", type=int, default=TrackerConfig.global_iterations,
                        help="the whole-sequence bundle adjustment's steps (its archive grows to global_frames)")
    args = parser.parse_args()
    if not KITCHEN.is_dir():
        raise SystemExit(f"track_memory: {KITCHEN}: no such folder (the 7-Scenes frames of ../shared/data)")
    load_kernels()
    stream = open_stream(KITCHEN)
    order = ping_pong(len(stream), args.passes)
    tracker = tracker_for(stream, TrackerConfig(global_iterations=args.global_iterations))
    samples = []
    print("| frames | RSS (MiB) |\n| --- | --- |")
    for count, i in enumerate(order, 1):
        # (timestamps must increase: frame count / 30 Hz, as a camera's)
        tracker(count / 30.0, stream.image(i))
        if count % args.every == 0:
            samples.append((count, resident_mib()))
            print(f"| {count} | {samples[-1][1]:.0f} |", flush=True)
    started = time.perf_counter()
    trajectory, _ = tracker.terminate()
    print(f"\nterminate(): {time.perf_counter() - started:.1f} s; RSS then {resident_mib():.0f} MiB, peak "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    late = [(c, m) for c, m in samples if c > len(stream)]
    if len(late) >= 2:
        (c0, m0), (c1, m1) = late[0], late[-1]
        print(f"\n{len(order)} frames, {int(trajectory.lost.sum())} lost; RSS {m0:.0f} MiB at frame {c0}, {m1:.0f} MiB "
              f"at frame {c1}: {1000 * (m1 - m0) / (c1 - c0):+.1f} MiB per 1000 frames")


if __name__ == "__main__":
    main()
