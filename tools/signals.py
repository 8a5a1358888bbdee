"""Stop signals for the long-running commands (``rwdither bench``, ``sim``, ``montecarlo``, ``design``,
``replay``).

SIGINT raises ``KeyboardInterrupt`` (Python's default); inside ``stop_signals()`` SIGTERM and SIGHUP
raise it too, in the main thread, and the ``StopSignal`` the block yields names the signal, so one
``except KeyboardInterrupt`` path zeroes the torque, disables the drive and closes the logs for all
three (a ``KeyboardInterrupt`` is a ``BaseException``: no ``except Exception`` on the way out
swallows it). ``deferred()`` keeps a further signal from breaking into that clean-up: it is noted
and the clean-up finishes. Exit codes are 128 + the signal's number (``fsw.errors.ExitCode``:
HANGUP 129, INTERRUPTED 130, TERMINATED 143). ``own_children()`` ends, on every way out of its block,
the processes started inside it (forked figure or replay pieces, a local Dask cluster's nannies and
workers) that are still alive, and reaps them.
"""
from __future__ import annotations

import signal
from collections.abc import Iterable, Iterator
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

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` again if a stop signal came: the handler's own raise is lost
        when the signal lands inside code that ignores exceptions (a garbage-collector callback, a
        ``__del__``, a weakref finalizer: Python prints "Exception ignored" and runs on). Long work
        calls this at each progress step, so such a stop still ends it there."""
        if self.signum is not None:
            raise KeyboardInterrupt(signal_name(self.signum))


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


@contextmanager
def stop_signals(sigint: bool = False) -> Iterator[StopSignal]:
    """SIGTERM and SIGHUP raise ``KeyboardInterrupt`` while the block runs (main thread only); the
    yielded ``StopSignal`` says which one came. ``sigint``: SIGINT is noted there too, so a block
    can tell a stop from an error even when the ``KeyboardInterrupt`` surfaced as another exception
    (one raised inside a module's import comes out as ``ImportError``)."""
    stop = StopSignal()

    def handler(signum: int, _frame) -> None:
        if stop.signum is None:
            stop.signum = signum
            raise KeyboardInterrupt(signal_name(signum))

    old = {s: signal.signal(s, handler) for s in STOP_SIGNALS + ((signal.SIGINT,) if sigint else ())}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# multiprocessing's helpers live as long as this process and clean up after it: not ours to end
_HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


def _children(exclude: set[int]) -> list:
    import psutil
    out = []
    for p in psutil.Process().children(recursive=True):
        if p.pid in exclude:
            continue
        try:
            if any(h in " ".join(p.cmdline()) for h in _HELPERS):
                continue
        except psutil.Error:
            pass                       # a zombie or gone: still reaped below
        out.append(p)
    return out


def end_children(exclude: Iterable[int] = (), grace_s: float = 3.0) -> list[int]:
    """Terminate (SIGTERM), then after ``grace_s`` kill, every descendant of this process not in
    ``exclude`` (multiprocessing's own helpers aside), and reap the direct children -> their pids."""
    import psutil
    procs = _children(set(exclude))
    for p in procs:
        try:
            p.terminate()
        except psutil.Error:
            pass
    _, alive = psutil.wait_procs(procs, timeout=grace_s)
    for p in alive:
        try:
            p.kill()
        except psutil.Error:
            pass
    psutil.wait_procs(alive, timeout=grace_s)
    return [p.pid for p in procs]


@contextmanager
def own_children(grace_s: float = 3.0) -> Iterator[None]:
    """The processes started inside the block (any depth) are ended and reaped on the way out, on
    every path (a stop signal, an error, a normal end whose clean-up left one behind); processes
    this one had before the block are left alone. A further signal waits for it (``deferred``)."""
    try:
        before = {p.pid for p in _children(set())}
    except Exception:                  # noqa: BLE001 (no psutil: nothing to end)
        before = None
    try:
        yield
    finally:
        if before is not None:
            with deferred():
                end_children(before, grace_s)


def stop_line(command: str, stop: StopSignal, what: str) -> str:
    """The one line a stopped command prints on stderr: ``rwdither CMD: stopped (SIGTERM); WHAT``."""
    return f"rwdither {command}: stopped ({stop.which().name}); {what}"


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
