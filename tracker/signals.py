"""SIGTERM and SIGHUP (sent by `timeout`, `docker stop`, systemd, SLURM, a closed terminal) end a run as Ctrl-C does,
so that what was computed is saved for them too: either raised in the main thread as `Terminated` (a
KeyboardInterrupt, for code that already saves on Ctrl-C), or recorded in a `StopRequest` that a loop checks between
steps (for a loop that must not be cut in the middle of one)."""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator, Optional

STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """A stop signal, raised where the main thread was."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@dataclass
class StopRequest:
    signum: Optional[int] = None
    """The stop signal received (SIGINT, SIGTERM or SIGHUP), or None."""


def signum_of(interrupt: KeyboardInterrupt) -> int:
    """The signal behind a KeyboardInterrupt: a `Terminated`'s, else SIGINT."""
    return getattr(interrupt, "signum", signal.SIGINT)


def exit_code(signum: int) -> int:
    """The shell's exit status for a run ended by this signal: 128 + its number (130 for Ctrl-C, 143 for SIGTERM)."""
    return 128 + int(signum)


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


@contextmanager
def _handling(signals, handler) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # handlers can only be set in the main thread
        return
    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def stop_signals_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise `Terminated` in the main thread (Ctrl-C stays Python's
    KeyboardInterrupt); the previous handlers come back after it."""

    def handler(signum, frame):
        raise Terminated(signum)

    with _handling(STOP_SIGNALS, handler):
        yield


@contextmanager
def stop_signals_as_request() -> Iterator[StopRequest]:
    """Within the block, SIGINT, SIGTERM and SIGHUP only set the yielded `StopRequest`; a second one ends the process
    at once (as the signal's default would)."""
    request = StopRequest()

    def handler(signum, frame):
        if request.signum is not None:
            raise SystemExit(exit_code(signum))
        request.signum = signum

    with _handling((signal.SIGINT, *STOP_SIGNALS), handler):
        yield request
