"""A frame stream that holds one frame back until the test opens a gate: timing in a streaming test by construction.

The tracker runs in a spawned process, which unpickles this class from this module (the tests' folders are on the
child's `sys.path` as on the parent's)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from dataparsers.stream import FrameStream


@dataclass
class GatedStream(FrameStream):
    gate_index: int = -1
    """The frame that is not read before `gate` exists."""
    gate: Optional[Path] = None
    """A file the test creates when the held frame may be read."""
    timeout: float = 120.0

    def image(self, i: int):
        if i == self.gate_index and self.gate is not None:
            deadline = time.monotonic() + self.timeout
            while not self.gate.exists():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"frame {i} was held for {self.timeout:.0f} s and the gate {self.gate} never opened")
                time.sleep(0.02)
        return super().image(i)
