"""The tracker's C++ kernels (`bundle_adjustment_edges.cpp`), built once per process; `None` where they cannot build
(bundle adjustment then runs its torch code)."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import Optional

from native.extension import CppExtension

DISABLE_ENV = "NERFVO_TRACKER_KERNELS"
"""Set to `torch` to force the torch code."""
EXTENSION = CppExtension(name="nerfvo_ba_edges", source=Path(__file__).with_name("bundle_adjustment_edges.cpp"),
                         what="C++ bundle adjustment kernel", disable_env=DISABLE_ENV)


def load_kernels(verbose: bool = False) -> Optional[ModuleType]:
    return EXTENSION.load(verbose)
