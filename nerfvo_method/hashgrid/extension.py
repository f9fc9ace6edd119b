"""The C++ hash-grid extension, built and loaded once per process; `None` (logged once) where it cannot build."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import Optional

from native.extension import CppExtension

DISABLE_ENV = "NERFVO_HASHGRID"
"""Set to `torch` to force nerfstudio's pure-torch path."""
EXTENSION = CppExtension(name="nerfvo_hashgrid", source=Path(__file__).with_name("hashgrid.cpp"),
                         what="C++ hash encoding", disable_env=DISABLE_ENV, openmp=True)


def load_extension(verbose: bool = False) -> Optional[ModuleType]:
    """The compiled module (built into torch's extension cache on first use, then reused), or `None` when the build
    is disabled or fails."""
    return EXTENSION.load(verbose)
