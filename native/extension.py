"""C++ extensions built with torch's `cpp_extension.load` into its extension cache, once per process, with a fallback:
`CppExtension.load()` is the compiled module, or `None` (the reason logged once) where it is disabled or cannot build,
in which case the caller runs its torch code."""

from __future__ import annotations

import logging
import os
import shutil
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Optional

LOG = logging.getLogger(__name__)


@dataclass
class CppExtension:
    """One C++ source compiled as a torch extension."""

    name: str
    """Module name (also its directory in torch's extension cache)."""
    source: Path
    what: str
    """What it is, for messages: 'C++ hash encoding'."""
    disable_env: str
    """Setting this environment variable to `torch` forces the torch fallback."""
    openmp: bool = False
    flags: tuple[str, ...] = ()
    """Further compiler flags."""
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _state: dict = field(default_factory=dict, repr=False)

    def load(self, verbose: bool = False) -> Optional[ModuleType]:
        with self._lock:
            if "module" in self._state:
                return self._state["module"]
            module = None
            if os.environ.get(self.disable_env, "").lower() == "torch":
                LOG.info("%s=torch: not using the %s", self.disable_env, self.what)
            else:
                try:
                    from torch.utils.cpp_extension import load

                    _put_ninja_on_path()
                    flags = (["-O3", "-fopenmp"] if self.openmp else ["-O3"]) + list(self.flags)
                    module = load(name=self.name, sources=[str(self.source)], extra_cflags=flags,
                                  extra_ldflags=["-fopenmp"] if self.openmp else [], verbose=verbose)
                except Exception as error:  # no compiler, no ninja, headers missing: fall back, say why
                    LOG.warning("%s unavailable (%s); using the slower torch code", self.what, error)
            self._state["module"] = module
            return module


def _put_ninja_on_path() -> None:
    """torch builds with the `ninja` on PATH; pip installs ours beside the interpreter, which an un-activated
    virtual environment leaves off PATH."""
    if shutil.which("ninja") is None:
        os.environ["PATH"] = os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", "")
