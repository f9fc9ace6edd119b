"""While mapping waits for the tracker (nerfvo-process, or ns-train after its last iteration), it says how far the
tracker is: frames, fps, keyframes and the time left."""

from __future__ import annotations

import threading
from pathlib import Path
from types import SimpleNamespace

from nerfvo_method import datamanager as datamanager_module
from nerfvo_method.datamanager import NerfVODataManager
from nerfvo_method.frontend.relay import TrackingStatus


def test_waiting_for_the_tracker_says_its_progress(monkeypatch):
    said = []
    monkeypatch.setattr(datamanager_module, "say", said.append)
    monkeypatch.setattr(datamanager_module, "PROGRESS_SECONDS", 0.01)
    done = threading.Event()
    frames = iter([50, 100, 125, 150])

    def status():
        count = next(frames, 150)
        if count == 150:
            done.set()
        return TrackingStatus(count, 150, 25.0, count == 150)

    frontend = SimpleNamespace(done=done, status=status, raise_if_failed=lambda: None, run_dir=Path("run"))
    manager = SimpleNamespace(frontend=frontend, store=SimpleNamespace(count=7), _reported=False)
    manager._say_progress = lambda: NerfVODataManager._say_progress(manager)
    NerfVODataManager.finish(manager)
    assert said[0] == "nerfvo: tracking, 50/150 frames at 25.0 fps, 7 keyframes, about 4 s left"
    assert said[1].startswith("nerfvo: tracking, 100/150 frames") and said[1].endswith("about 2 s left")
    assert said[-1].startswith("nerfvo: tracked 150 frames at 25.0 fps, 7 keyframes")
