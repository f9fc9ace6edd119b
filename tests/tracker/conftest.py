"""Fixtures shared by the tracker's tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def kernel():
    """The C++ Lucas-Kanade kernel (`tracker.lucas_kanade`); the test is skipped where it did not build."""
    from tracker.lucas_kanade import load_lucas_kanade

    module = load_lucas_kanade()
    if module is None:
        pytest.skip("the C++ Lucas-Kanade kernel did not build")
    return module
