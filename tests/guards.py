"""Test guards shared by the suite."""
from __future__ import annotations

import signal
from contextlib import contextmanager


class Hang(Exception):
    """The guarded body ran past its bound (an endless loop, not slowness)."""


@contextmanager
def no_hang(seconds: float = 20.0):
    """Fail (instead of hanging the suite) when the body runs past ``seconds``: a guard against
    endless loops, far above what the body needs, not a speed check."""
    def fire(signum, frame):
        raise Hang(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
