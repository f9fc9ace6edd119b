"""A resumed run (`ns-train nerfvo --load-dir OLD/nerfstudio_models`) takes the old run's finished tracking instead of
tracking the sequence again: its keyframes, their priors and poses, and the scene transform are copied into the new
run's folder, which then replays them (the dataparser's 'replay' mode)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Optional

from nerfvo_method.frontend.keyframe_files import INDEX, has_keyframes, read_pose_table
from nerfvo_method.scene_transform import SCENE_TRANSFORM

LOGGER = logging.getLogger(__name__)

TRACKING_FILES = ("keyframes.txt", INDEX, SCENE_TRANSFORM, "trajectory_tracking.txt", "runtime_tracking.json")
"""What a run's tracking leaves in its folder (besides `keyframes/`), copied whole to the resumed run."""


def run_of_checkpoint(load_dir: Optional[Path], load_checkpoint: Optional[Path]) -> Optional[Path]:
    """The run folder that `--load-dir` (RUN/nerfstudio_models) or `--load-checkpoint` (RUN/nerfstudio_models/
    step-N.ckpt) points into, or None."""
    if load_checkpoint is not None:
        return Path(load_checkpoint).parent.parent
    if load_dir is not None:
        return Path(load_dir).parent
    return None


def unfinished_tracking(run_dir: Path) -> Optional[str]:
    """Why `run_dir`'s tracking cannot be reused (None where it is complete: the tracker reached the end of the
    sequence and every keyframe it made is in the keyframe table)."""
    run_dir = Path(run_dir)
    runtime = run_dir / "runtime_tracking.json"
    if not has_keyframes(run_dir) or not (run_dir / SCENE_TRANSFORM).is_file() or not runtime.is_file():
        return "it holds no keyframes"
    try:
        summary = json.loads(runtime.read_text())
        rows = len(read_pose_table(run_dir / "keyframes.txt")[0])
    except (OSError, ValueError) as err:
        return f"its tracking files cannot be read ({err})"
    if not summary.get("finished"):
        return f"its tracking stopped after {summary.get('tracking_frames', 0)} frames"
    if rows != summary.get("keyframes"):
        return f"{rows} of its {summary.get('keyframes')} keyframes have priors"
    return None


def reuse_tracking(previous: Path, run_dir: Path) -> bool:
    """Copies `previous`'s complete tracking into `run_dir`; False (logged with the reason) where it is not complete
    and the sequence must be tracked again."""
    previous, run_dir = Path(previous), Path(run_dir)
    if previous.resolve() == run_dir.resolve():
        return has_keyframes(run_dir)
    reason = unfinished_tracking(previous)
    if reason is not None:
        LOGGER.warning("resuming from %s: the sequence is tracked again, as %s", previous, reason)
        return False
    run_dir.mkdir(parents=True, exist_ok=True)
    shutil.copytree(previous / "keyframes", run_dir / "keyframes", dirs_exist_ok=True)
    for name in TRACKING_FILES:
        shutil.copy2(previous / name, run_dir / name)
    return True
