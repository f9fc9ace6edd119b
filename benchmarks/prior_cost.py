"""What NeRF-VO's priors cost a mapping iteration: plain nerfacto against both priors on, alternately in one process.

    .venv/bin/python benchmarks/prior_cost.py DATA [--iterations 20] [--profile cpu] [--normal-rays 0 256]

Pipelines (all on DATA's ground-truth poses, the same rays and samples each iteration, see `training_step.py`):
'plain' (nerfacto's own losses, no normals rendered) and 'priors' (the dataset's depth as the dense prior: the
depth-KL and normal losses) once per --normal-rays value (`--pipeline.model.normal-num-rays`: 0 renders the
normals of every ray, as the paper; the CPU profile's default is 256). They run in turn, one iteration each, so that
the machine's changing speed hits all of them alike. Prints seconds per iteration and the ratio to 'plain' (the
mapping issue's target: 1.3x).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from training_step import make_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", type=Path)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--profile", default="cpu")
    parser.add_argument("--normal-rays", type=int, nargs="+", default=[0, 256])
    args = parser.parse_args()

    steps = {"plain": make_step(args.data, args.profile, plain=True)}
    for rays in args.normal_rays:
        name = f"priors, normals of {rays} rays" if rays else "priors, normals of every ray"
        steps[name] = make_step(args.data, args.profile, priors=True, normal_num_rays=rays)
    times: dict[str, list[float]] = {name: [] for name in steps}
    for iteration in range(args.iterations + 2):
        for name, step in steps.items():
            seconds, _ = step()
            if iteration >= 2:  # two warm-up iterations
                times[name].append(seconds)
    mean = {name: sum(values) / len(values) for name, values in times.items()}
    rays = steps["plain"].rays
    print(f"\n{args.profile} profile, {rays} rays, {args.iterations} iterations each, alternating\n")
    print("| pipeline | s / iteration | x plain |")
    print("| --- | --- | --- |")
    for name, seconds in mean.items():
        print(f"| {name} | {seconds:.4f} | {seconds / mean['plain']:.2f} |")


if __name__ == "__main__":
    main()
