"""Seconds per mapping (nerfacto) training iteration on this machine, for each profile, and peak memory.

    .venv/bin/python benchmarks/train_speed.py DATA [--iterations 10] [--profiles cpu paper] [--variants nerfvo]

Variants: 'nerfvo' (the method's defaults: normals rendered, no dense prior on ground-truth poses), 'plain' (nerfacto's
losses only, no normals), 'priors' (the dataset's depth as the dense prior: depth-KL and normal losses on).

Each profile runs in its own process (so that peak RSS is its own), on the sequence's ground-truth poses (the poses
do not change the cost of an iteration), with the rays per batch the profile sets unless --rays is given.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path


def measure(data: Path, profile: str, iterations: int, rays: int | None, variant: str = "nerfvo") -> dict:
    import torch

    from training_step import make_step

    step = make_step(data, profile, rays, priors=variant == "priors", plain=variant == "plain")
    times = [step()[0] for _ in range(iterations + 2)][2:]  # two warm-up iterations
    return {
        "profile": profile,
        "variant": variant,
        "rays": step.rays,
        "seconds_per_iteration": sum(times) / len(times),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", type=Path)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--profiles", nargs="+", default=["cpu", "paper"])
    parser.add_argument("--rays", type=int, default=None)
    parser.add_argument("--variants", nargs="+", default=["nerfvo"], choices=["nerfvo", "plain", "priors"])
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--variant", default="nerfvo", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.data, args.one, args.iterations, args.rays, args.variant)))
        return
    rows = []
    for profile in args.profiles:
        for variant in args.variants:
            cmd = [sys.executable, __file__, str(args.data), "--iterations", str(args.iterations), "--one", profile,
                   "--variant", variant]
            if args.rays:
                cmd += ["--rays", str(args.rays)]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
            rows.append(json.loads(out))
    print("| profile | variant | rays | s / iteration | peak RSS (MiB) |\n| --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['profile']} | {r['variant']} | {r['rays']} | {r['seconds_per_iteration']:.3f} | "
              f"{r['peak_rss_mib']:.0f} |")


if __name__ == "__main__":
    main()
