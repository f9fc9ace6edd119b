"""The tracker's threads: torch and numpy's BLAS kept on one thread in the process that tracks.

The tracker's torch and numpy work is small (4x4 to 60x60 matrices, a few thousand points), and the threads that
torch (OpenMP) and numpy's OpenBLAS start for it spin while idle. On a 2-core machine they take the core that
OpenCV's Lucas-Kanade runs its second thread on (measurements: docs/decisions.md). nerfvo's own processes track in a
process of their own (`nerfvo_method/frontend/tracking_process.py`), so the limits reach nothing else there; a
program that tracks in the process it trains in gets them too.
"""

from __future__ import annotations

import logging

LOGGER = logging.getLogger(__name__)
_DONE: list = []


def one_thread_each() -> None:
    """Sets torch and numpy's BLAS to one thread for the rest of the process (once; without threadpoolctl, torch
    alone)."""
    if _DONE:
        return
    import torch

    torch.set_num_threads(1)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # a dependency of the project; without it the tracker is only slower
        LOGGER.warning("threadpoolctl is not installed: numpy's BLAS threads may slow tracking down")
        _DONE.append(None)
        return
    _DONE.append(threadpool_limits(limits=1, user_api="blas"))
