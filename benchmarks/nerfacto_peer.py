"""Stock nerfacto (nerfstudio's own, no nerfvo code) trained on a dataset for a fixed number of iterations and scored
by `ns-eval` on nerfstudio's held-out frames: how good a NeRF a system's poses give.

On a CPU it runs shrunk (the sizes of nerfvo's `cpu` profile: 8 levels, a 2^15 table, 1024 rays a batch), with
nerfstudio's camera optimizer off, so that the poses are used as they are. nerfacto builds LPIPS, whose AlexNet
weights torchvision would download; where they are not on the machine, random ones are made in a private TORCH_HOME
and LPIPS is not reported. nerfstudio's `ns-eval` scores the held-out frames (every tenth, nerfstudio's split).
Both run through `benchmarks/nerfacto_train.py`, which samples the rays in the trainer's process: a training is
reproducible from its seed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

CPU_ARGS = [
    "--machine.device-type", "cpu", "--mixed-precision", "False", "--pipeline.datamanager.images-on-gpu", "False",
    "--pipeline.datamanager.train-num-rays-per-batch", "1024", "--pipeline.model.num-levels", "8",
    "--pipeline.model.log2-hashmap-size", "15", "--pipeline.model.max-res", "1024", "--pipeline.model.hidden-dim", "32",
    "--pipeline.model.hidden-dim-color", "32", "--pipeline.model.num-nerf-samples-per-ray", "16",
    "--pipeline.model.num-proposal-samples-per-ray", "32", "16",
    "--pipeline.model.eval-num-rays-per-chunk", "4096",
]


def _torch_home(work: Path) -> Optional[Path]:
    """A TORCH_HOME with random AlexNet weights where the real ones are absent (LPIPS then meaningless)."""
    import torch
    import torchvision

    from nerfvo_method.offline import alexnet_weights_path

    if alexnet_weights_path().is_file():
        return None
    home = work / "torch"
    weights = home / "hub" / alexnet_weights_path().relative_to(torch.hub.get_dir())
    weights.parent.mkdir(parents=True, exist_ok=True)
    torch.save(torchvision.models.alexnet().state_dict(), weights)
    return home


def train_and_score(dataset: Path, iterations: int, work: Path, cpu: bool = True, seed: int = 42) -> dict:
    """{'psnr', 'ssim', 'lpips' (None with random weights), 'train_seconds'} of nerfacto on `dataset`, trained with
    nerfstudio's seed `seed` (its default 42) through `benchmarks/nerfacto_train.py`: the same seed, dataset and
    arguments give the same scores."""
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    home = _torch_home(work)
    if home is not None:
        env["TORCH_HOME"] = str(home)
    script = str(Path(__file__).with_name("nerfacto_train.py"))
    command = [sys.executable, script, "train", "--data", str(dataset),
               "--machine.seed", str(seed), "--output-dir", str(work / "runs"),
               "--experiment-name", "peer", "--timestamp", "run", "--max-num-iterations", str(iterations),
               "--steps-per-eval-batch", str(10 * iterations), "--steps-per-eval-image", str(10 * iterations),
               "--steps-per-eval-all-images", str(10 * iterations), "--vis", "tensorboard",
               "--pipeline.model.camera-optimizer.mode", "off", *(CPU_ARGS if cpu else [])]
    start = time.perf_counter()
    result = subprocess.run(command, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if result.returncode != 0:
        raise RuntimeError(f"nerfacto failed on {dataset}: {result.stderr[-2000:]}")
    config = work / "runs" / "peer" / "nerfacto" / "run" / "config.yml"
    scores = work / "eval.json"
    result = subprocess.run([sys.executable, script, "eval", "--load-config", str(config), "--output-path", str(scores)],
                            env=env, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"ns-eval failed on {config}: {result.stderr[-2000:]}")
    values = json.loads(scores.read_text())["results"]
    return {"psnr": values["psnr"], "ssim": values["ssim"], "lpips": None if home is not None else values["lpips"],
            "train_seconds": seconds}
