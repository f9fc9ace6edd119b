from __future__ import annotations

import multiprocessing as mp
import os
import time

import pytest

from nerfvo_method.frontend.tracking_process import ParentGone, sender


def test_sender_gives_up_on_a_full_queue_once_the_parent_is_gone():
    """A tracker whose parent died must not block forever on the bounded queue that nobody reads."""
    out = mp.get_context("spawn").Queue(maxsize=1)
    out.put("first")
    time.sleep(0.1)  # let the feeder thread move it into the pipe
    put = sender(out, parent=-1, poll_seconds=0.05)  # -1: never this process's parent, as after the parent's death
    start = time.perf_counter()
    with pytest.raises(ParentGone):
        put("second")
    assert time.perf_counter() - start < 2.0
    assert out.get(timeout=1) == "first"


def test_sender_delivers_while_the_parent_lives():
    out = mp.get_context("spawn").Queue(maxsize=1)
    put = sender(out, parent=os.getppid(), poll_seconds=0.05)
    put("item")
    assert out.get(timeout=1) == "item"
