from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
BIN = Path(sys.executable).parent


def run_command(args: list[str], cwd: Path, timeout: float = 600, env_extra: dict | None = None):
    """Runs one of the installed commands (ns-train, nerfvo-synth, ...) from the test's own environment."""
    env = dict(os.environ)
    env.setdefault("MPLBACKEND", "Agg")
    env.update(env_extra or {})
    exe = BIN / args[0]
    return subprocess.run(
        [str(exe), *args[1:]], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="session")
def tiny_sequence(tmp_path_factory) -> Path:
    """A 12-frame 64x48 synthetic sequence, rendered once per test session."""
    from dataparsers.synthetic.writer import generate_sequence

    return generate_sequence(tmp_path_factory.mktemp("tiny") / "seq", num_frames=12, width=64, height=48, seed=3)


def shared_data(name: str) -> Path:
    path = SHARED / "data" / name
    if not path.is_dir():
        pytest.skip(f"{path} is absent (the shared data is not beside this checkout)")
    return path
