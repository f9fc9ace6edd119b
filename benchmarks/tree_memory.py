"""The peak resident memory of this process's children and their descendants together (a command that starts its
own processes, as nerfvo-process starts the tracker's), sampled on a thread while a block runs.

    with ChildMemory() as memory:
        subprocess.run(command)
    memory.peak_mib, memory.peak_largest_mib
"""

from __future__ import annotations

import threading

import psutil


class ChildMemory:
    """Samples the summed resident memory (MiB) of every descendant of this process every `interval` seconds."""

    def __init__(self, interval: float = 0.1):
        self.interval = interval
        self.peak_mib = 0.0
        """The largest sum over the descendants at one sample."""
        self.peak_largest_mib = 0.0
        """The largest single descendant at one sample."""
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        me = psutil.Process()
        while not self._done.wait(self.interval):
            sizes = []
            for child in me.children(recursive=True):
                try:
                    sizes.append(child.memory_info().rss / 2**20)
                except psutil.Error:  # ended between the listing and the reading
                    pass
            if sizes:
                self.peak_mib = max(self.peak_mib, sum(sizes))
                self.peak_largest_mib = max(self.peak_largest_mib, max(sizes))

    def __enter__(self) -> "ChildMemory":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join()
