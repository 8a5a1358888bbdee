"""What the simulated serial devices share (NSP wheel, torque sensors): the pseudo-terminals they
serve on, and the real-time clock their sampling runs on (``run_at_rate``).

``open_raw_pty``: a pty pair in raw mode (no echo, no line discipline, 8-bit clean) -> (master fd,
slave fd, slave path); a driver opens the slave path as it would a serial port, the device reads and
writes the master. ``master_writer``: a function writing a whole frame to the master. ``close_fds``:
release fds, ignoring ones already gone. The device keeps the slave fd open itself, so the pty (and
its raw settings) persists while a driver closes and reopens the path.
"""
from __future__ import annotations

import os
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterable


def open_raw_pty(blocking: bool = True) -> tuple[int, int, str]:
    """A raw pty pair -> (master, slave, slave path). ``blocking=False``: a non-blocking master, so
    that a device whose reader has gone drops frames (``BlockingIOError``) instead of stalling."""
    master, slave = os.openpty()
    try:
        tty.setraw(master, termios.TCSANOW)
        tty.setraw(slave, termios.TCSANOW)
        os.set_blocking(master, blocking)
        return master, slave, os.ttyname(slave)
    except OSError:
        close_fds((master, slave))
        raise


def master_writer(master: int) -> Callable[[bytes], None]:
    """``write(data)``: all of ``data`` to ``master`` (a non-blocking one raises
    ``BlockingIOError`` when the pty buffer is full)."""
    def write(data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.write(master, view)
            view = view[n:]
    return write


def close_fds(fds: Iterable[int | None]) -> None:
    for fd in fds:
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


def run_at_rate(rate_hz: float, stop: threading.Event, emit: Callable[[float], None],
                counters: dict[str, int]) -> None:
    """Call ``emit(k / rate_hz)`` for k = 0, 1, ... at that wall-clock rate until ``stop`` is set.

    When the host (not the device) falls behind by whole periods they are skipped, not burst out
    as catch-up samples, and each such skip counts one ``counters["overruns"]``: sequence numbers
    are not used up, so a receiver's gap counter measures line faults only, and the device time
    passed to ``emit`` still shows the late sample."""
    period_s = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    while not stop.is_set():
        emit(k * period_s)
        k += 1
        deadline = t0 + k * period_s
        now = time.monotonic()
        if now > deadline + period_s:
            counters["overruns"] += 1
            k += int((now - deadline) / period_s)
            deadline = t0 + k * period_s
        stop.wait(max(0.0, deadline - time.monotonic()))
