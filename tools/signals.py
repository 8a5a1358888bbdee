"""Stop signals for the long-running commands (``rwdither bench``, ``rwdither sim``).

SIGINT raises ``KeyboardInterrupt`` (Python's default); inside ``stop_signals()`` SIGTERM and SIGHUP
raise it too, in the main thread, and the ``StopSignal`` the block yields names the signal, so one
``except KeyboardInterrupt`` path zeroes the torque, disables the drive and closes the logs for all
three (a ``KeyboardInterrupt`` is a ``BaseException``: no ``except Exception`` on the way out
swallows it). ``deferred()`` keeps a further signal from breaking into that clean-up: it is noted
and the clean-up finishes. Exit codes are 128 + the signal's number (``fsw.errors.ExitCode``:
HANGUP 129, INTERRUPTED 130, TERMINATED 143).
"""
from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

from rwdither.fsw.errors import ExitCode

STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
EXIT_CODES = {signal.SIGINT: ExitCode.INTERRUPTED, signal.SIGTERM: ExitCode.TERMINATED,
              signal.SIGHUP: ExitCode.HANGUP}


class StopSignal:
    """Which signal stopped the block (``signum``; None: none, or Ctrl-C's own SIGINT)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def which(self) -> signal.Signals:
        """The stopping signal of a ``KeyboardInterrupt`` caught in the block."""
        return signal.Signals(self.signum) if self.signum is not None else signal.SIGINT

    def exit_code(self) -> ExitCode:
        return EXIT_CODES[self.which()]


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


@contextmanager
def stop_signals() -> Iterator[StopSignal]:
    """SIGTERM and SIGHUP raise ``KeyboardInterrupt`` while the block runs (main thread only); the
    yielded ``StopSignal`` says which one came."""
    stop = StopSignal()

    def handler(signum: int, _frame) -> None:
        if stop.signum is None:
            stop.signum = signum
            raise KeyboardInterrupt(signal_name(signum))

    old = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextmanager
def deferred() -> Iterator[list[int]]:
    """SIGINT, SIGTERM and SIGHUP are recorded (in the yielded list), not raised, while the block runs."""
    got: list[int] = []
    sigs = (signal.SIGINT,) + STOP_SIGNALS
    old = {s: signal.signal(s, lambda signum, _f: got.append(signum)) for s in sigs}
    try:
        yield got
    finally:
        for s, h in old.items():
            signal.signal(s, h)
