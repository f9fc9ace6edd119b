"""`nerfvo-eval --load-config RUN/config.yml [--gt-mesh MESH] --output-dir DIR`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import tyro

from nerfvo_method.eval.run import EvalOptions


@dataclass
class EvalCommand:
    """Evaluates a finished nerfvo run: ATE (Sim(3), tracking and refined, keyframes and all frames), novel views
    (PSNR, SSIM, LPIPS when its weights are local) at the ground-truth poses, the mesh against a reference (accuracy,
    completion, precision / recall / F1), runtime; writes metrics.json, metrics.md and pictures."""

    load_config: Path
    """The run's config.yml."""
    output_dir: Path = Path("eval")
    """Where metrics.json, metrics.md, the pictures and the culled mesh go."""
    gt_mesh: Optional[Path] = None
    """Reference mesh (ground-truth world, metres); default: the sequence's mesh.ply, else a TSDF of its depth."""
    options: EvalOptions = field(default_factory=EvalOptions)


def main() -> None:
    command = tyro.cli(EvalCommand)
    if not command.load_config.is_file():
        raise SystemExit(f"nerfvo-eval: {command.load_config}: no such file")
    from rich.console import Console

    from dataparsers.stream import DataError
    from nerfvo_method.eval.run import evaluate

    try:
        evaluate(command.load_config, command.output_dir, command.gt_mesh, command.options, Console())
    except DataError as err:
        raise SystemExit(f"nerfvo-eval: {err}") from None


if __name__ == "__main__":
    main()
