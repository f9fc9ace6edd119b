"""Seconds per mapping training iteration with nerfstudio's torch hash encoding and with nerfvo's C++ one, measured
alternately in one process, for the paper's (default nerfacto) configuration and the CPU profile.

    .venv/bin/python benchmarks/hashgrid_speed.py DATA [--iterations 5] [--profiles paper cpu] [--rays 1024 4096]

DATA is a generated sequence (`nerfvo-synth`); the poses are its ground truth (poses do not change an iteration's
cost). Both pipelines start from the same seed, so their losses can be compared too.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from training_step import make_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", type=Path)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--profiles", nargs="+", default=["paper", "cpu"])
    parser.add_argument("--rays", nargs="+", type=int, default=[1024, 4096])
    args = parser.parse_args()

    from nerfvo_method.hashgrid.extension import load_extension

    if load_extension() is None:
        raise SystemExit("the C++ hash encoding did not build: nothing to compare (see the log above)")
    rows = []
    for profile in args.profiles:
        for rays in args.rays:
            torch_step = make_step(args.data, profile, rays, cpu_hash_encoding=False)
            ours_step = make_step(args.data, profile, rays, cpu_hash_encoding=True)
            times = {"torch": [], "ours": []}
            losses = {"torch": 0.0, "ours": 0.0}
            for i in range(args.iterations + 1):  # the first iteration of each is warm-up
                for name, step in (("torch", torch_step), ("ours", ours_step)):
                    seconds, losses[name] = step()
                    if i > 0:
                        times[name].append(seconds)
            t_torch = sum(times["torch"]) / len(times["torch"])
            t_ours = sum(times["ours"]) / len(times["ours"])
            rows.append((profile, rays, t_torch, t_ours, t_torch / t_ours, losses["torch"], losses["ours"]))
            print(f"{profile} {rays}: torch {t_torch:.3f} s, ours {t_ours:.3f} s, x{t_torch / t_ours:.1f}", flush=True)
            del torch_step, ours_step
    print("\n| profile | rays | nerfstudio torch (s/it) | nerfvo C++ (s/it) | speed-up | last loss torch / C++ |")
    print("| --- | --- | --- | --- | --- | --- |")
    for profile, rays, a, b, r, la, lb in rows:
        print(f"| {profile} | {rays} | {a:.3f} | {b:.3f} | {r:.1f}x | {la:.4f} / {lb:.4f} |")


if __name__ == "__main__":
    main()
