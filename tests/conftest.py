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
    """Runs one of the installed commands (ns-train, nerfvo-synth, ...) from the test's own environment. A command
    still running after `timeout` s gets SIGABRT, on which Python's faulthandler prints every thread's stack, and the
    test fails with the end of its output."""
    import signal

    env = dict(os.environ)
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("PYTHONFAULTHANDLER", "1")
    env.update(env_extra or {})
    exe = BIN / args[0]
    process = subprocess.Popen([str(exe), *args[1:]], cwd=cwd, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = process.communicate(timeout=timeout)
        return subprocess.CompletedProcess(args, process.returncode, stdout, stderr)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGABRT)  # the command and the processes it started
    try:
        stdout, stderr = process.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        stdout, stderr = process.communicate()
    pytest.fail(f"{args[0]} still ran after {timeout} s; the end of its output:\n{stdout[-3000:]}\n"
                f"{stderr[-8000:]}", pytrace=False)


def sigterm_once_training(args: list[str], cwd: Path, timeout: float = 300) -> tuple[int, str]:
    """Starts one of the installed commands, sends it SIGTERM once nerfstudio logs training iterations, and returns
    (its exit status, its output)."""
    import re
    import signal
    import time

    log = cwd / "log.txt"
    with open(log, "w") as stream:
        process = subprocess.Popen([str(BIN / args[0]), *args[1:]], cwd=cwd, stdout=stream,
                                   stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + timeout
    step_line = re.compile(r"^\s*\d+ \(\d+\.\d+%\)", re.M)
    while process.poll() is None and time.monotonic() < deadline and not step_line.search(log.read_text()):
        time.sleep(0.5)  # until training iterations are being logged
    assert process.poll() is None, log.read_text()[-3000:]
    process.send_signal(signal.SIGTERM)
    process.wait(timeout=timeout)
    return process.returncode, log.read_text()


@pytest.fixture(scope="session")
def tiny_sequence(tmp_path_factory) -> Path:
    """A 12-frame 64x48 synthetic sequence, rendered once per test session."""
    from dataparsers.synthetic.writer import generate_sequence

    return generate_sequence(tmp_path_factory.mktemp("tiny") / "seq", num_frames=12, width=64, height=48, seed=3)


def long_folder(tiny_sequence: Path, folder: Path, frames: int) -> Path:
    """An image folder of `frames` frames going back and forth over the tiny sequence's 12 (hard links)."""
    folder.mkdir()
    sources = sorted((tiny_sequence / "results").glob("frame*.jpg"))
    cycle = sources + sources[-2:0:-1]
    for i in range(frames):
        os.link(cycle[i % len(cycle)], folder / f"{i:05d}.jpg")
    import json

    c = json.loads((tiny_sequence / "cam.json").read_text())
    (folder / "calib.txt").write_text(f"{c['fx']} {c['fy']} {c['cx']} {c['cy']}\n")
    return folder


def shared_data(name: str) -> Path:
    path = SHARED / "data" / name
    if not path.is_dir():
        pytest.skip(f"{path} is absent (the shared data is not beside this checkout)")
    return path


@pytest.fixture(scope="module")
def kernel():
    """The tracker's C++ Lucas-Kanade kernel (`tracker.lucas_kanade`); the test is skipped where it did not build."""
    from tracker.lucas_kanade import load_lucas_kanade

    module = load_lucas_kanade()
    if module is None:
        pytest.skip("the C++ Lucas-Kanade kernel did not build")
    return module
