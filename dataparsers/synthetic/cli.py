"""`nerfvo-synth OUT`: renders the embedded default sequence."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import tyro
from rich.console import Console
from rich.progress import Progress

from dataparsers.synthetic.variation import Variation
from dataparsers.synthetic.writer import generate_sequence


@dataclass
class SynthArgs:
    """Renders a procedural indoor room along a hand-held camera path, in the Replica (NICE-SLAM) layout."""

    out: tyro.conf.Positional[Path]
    """Folder to write the sequence to (created if missing)."""
    frames: int = 300
    """Number of frames."""
    width: int = 320
    """Image width in pixels."""
    height: int = 240
    """Image height in pixels."""
    seed: int = 0
    """Seed of the room's layout, textures and camera path; the same seed gives the same sequence."""
    supersample: int = 1
    """n > 1 averages each pixel over n x n rays (a sensor's box filter: fine texture blends rather than aliases),
    n^2 times the rendering time; 1 (the default, and every benchmark's data) casts one ray through each centre."""
    variation: tyro.conf.OmitArgPrefixes[Variation] = field(default_factory=Variation)
    """The camera's motion, the texture family and the sensor (--motion, --speed, --texture, --photos, --exposure,
    --noise, --blur)."""


def main(args: SynthArgs) -> None:
    console = Console()
    start = time.perf_counter()
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("rendering", total=args.frames)
        generate_sequence(
            args.out, args.frames, args.width, args.height, args.seed,
            progress=lambda done, total: progress.update(task, completed=done), supersample=args.supersample,
            variation=args.variation,
        )
    console.print(
        f"wrote {args.frames} frames of {args.width}x{args.height} (seed {args.seed}"
        f"{f', {args.supersample}x{args.supersample} rays a pixel' if args.supersample > 1 else ''}) to {args.out} "
        f"in {time.perf_counter() - start:.1f} s"
    )


def entrypoint() -> None:
    args = tyro.cli(SynthArgs)
    try:
        main(args)
    except (ValueError, OSError) as err:
        raise SystemExit(f"nerfvo-synth: {err}") from None
