"""The memory benchmark's long sequence: the frames played forward and back, each step to a neighbouring frame."""

import numpy as np

from benchmarks.track_memory import ping_pong


def test_ping_pong_steps_to_a_neighbour_and_turns_round_without_repeating_a_frame():
    order = ping_pong(5, 3)
    assert order == [0, 1, 2, 3, 4, 3, 2, 1, 0, 1, 2, 3, 4]
    long = ping_pong(400, 4)
    assert len(long) == 1 + 4 * 399
    assert set(np.abs(np.diff(long))) == {1}
    assert ping_pong(7, 1) == list(range(7))
