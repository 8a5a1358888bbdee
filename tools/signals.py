"""Stop signals for the long-running commands (``rwdither bench``, ``rwdither sim``).

SIGINT raises ``KeyboardInterrupt`` (Python's default); inside ``stop_signals()`` SIGTERM and SIGHUP
raise :class:`Terminated` the same way, in the main thread, so one ``except`` path zeroes the torque,
disables the drive and closes the logs for all three. ``deferred()`` keeps a second signal from
breaking into that clean-up: it is noted and the clean-up finishes. Exit codes are 128 + the
signal's number (``fsw.errors.ExitCode``: HANGUP 129, INTERRUPTED 130, TERMINATED 143).
"""
from __future__ import annotations

import signal
from contextlib import contextmanager
from typing import Iterator

from rwdither.fsw.errors import ExitCode

STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
EXIT_CODES = {signal.SIGINT: ExitCode.INTERRUPTED, signal.SIGTERM: ExitCode.TERMINATED,
              signal.SIGHUP: ExitCode.HANGUP}


class Terminated(BaseException):
    """SIGTERM or SIGHUP (a ``BaseException``, like ``KeyboardInterrupt``: no ``except Exception``
    on the way out swallows it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> ExitCode:
        return EXIT_CODES[signal.Signals(self.signum)]


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


def _raise(signum: int, _frame) -> None:
    raise Terminated(signum)


@contextmanager
def stop_signals() -> Iterator[None]:
    """SIGTERM and SIGHUP raise ``Terminated`` while the block runs (main thread only)."""
    old = {s: signal.signal(s, _raise) for s in STOP_SIGNALS}
    try:
        yield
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
