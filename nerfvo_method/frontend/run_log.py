"""`RUN/nerfvo.log`: the tracker's, the dense stage's and the trainer's messages, with timestamps, beside config.yml.

The trainer's process and the tracker's process both append to it through the standard `logging` tree; warnings
still reach the console as they did without it."""

from __future__ import annotations

import logging
from pathlib import Path

LOG_NAME = "nerfvo.log"
FORMAT = "%(asctime)s %(processName)s %(name)s %(levelname)s: %(message)s"


def log_to_run_dir(run_dir: Path) -> logging.Handler:
    """Adds a handler that appends INFO and above to `run_dir/nerfvo.log` to the root logger (once per file) and
    returns it; where the root logger had no handler, warnings get one on stderr (Python's default, kept)."""
    root = logging.getLogger()
    path = (Path(run_dir) / LOG_NAME).resolve()
    for handler in root.handlers:
        if isinstance(handler, logging.FileHandler) and Path(handler.baseFilename) == path:
            return handler
    if not root.handlers:
        console = logging.StreamHandler()
        console.setLevel(logging.WARNING)
        console.setFormatter(logging.Formatter("%(message)s"))
        root.addHandler(console)
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path, mode="a", encoding="utf-8")
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter(FORMAT))
    root.addHandler(handler)
    if root.level == logging.NOTSET or root.level > logging.INFO:
        root.setLevel(logging.INFO)
    return handler


def say(message: str) -> None:
    """A message for the console (nerfstudio's) and the run's log."""
    from nerfstudio.utils.rich_utils import CONSOLE

    CONSOLE.print(message)
    logging.getLogger("nerfvo").info(message)


def stop_logging(handler: logging.Handler) -> None:
    """Takes a handler of `log_to_run_dir` off the root logger and closes its file."""
    logging.getLogger().removeHandler(handler)
    handler.close()
