"""Builds and loads the C++ hash-grid extension once per process; `None` (logged once) where it cannot build."""

from __future__ import annotations

import logging
import os
import shutil
import sys
import threading
from pathlib import Path
from types import ModuleType
from typing import Optional

LOG = logging.getLogger(__name__)
SOURCE = Path(__file__).with_name("hashgrid.cpp")
NAME = "nerfvo_hashgrid"
DISABLE_ENV = "NERFVO_HASHGRID"
"""Set to `torch` to force nerfstudio's pure-torch path."""

_lock = threading.Lock()
_state: dict = {}


def load_extension(verbose: bool = False) -> Optional[ModuleType]:
    """The compiled module (built into torch's extension cache on first use, then reused), or `None` when the build
    is disabled or fails; the reason is logged once."""
    with _lock:
        if "module" in _state:
            return _state["module"]
        module = None
        if os.environ.get(DISABLE_ENV, "").lower() == "torch":
            LOG.info("%s=torch: using nerfstudio's pure-torch hash encoding", DISABLE_ENV)
        else:
            try:
                from torch.utils.cpp_extension import load

                _put_ninja_on_path()

                module = load(name=NAME, sources=[str(SOURCE)], extra_cflags=["-O3", "-fopenmp"], extra_ldflags=["-fopenmp"], verbose=verbose)
            except Exception as error:  # no compiler, no ninja, headers missing: fall back, say why
                LOG.warning("C++ hash encoding unavailable (%s); using nerfstudio's slower torch path", error)
        _state["module"] = module
        return module


def _put_ninja_on_path() -> None:
    """torch builds with the `ninja` on PATH; pip installs ours beside the interpreter, which an un-activated
    virtual environment leaves off PATH."""
    if shutil.which("ninja") is None:
        os.environ["PATH"] = os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", "")
