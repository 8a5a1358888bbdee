"""The pseudo-terminals the simulated serial devices serve on (NSP wheel, torque sensors).

``open_raw_pty``: a pty pair in raw mode (no echo, no line discipline, 8-bit clean) -> (master fd,
slave fd, slave path); a driver opens the slave path as it would a serial port, the device reads and
writes the master. ``master_writer``: a function writing a whole frame to the master. ``close_fds``:
release fds, ignoring ones already gone. The device keeps the slave fd open itself, so the pty (and
its raw settings) persists while a driver closes and reopens the path.
"""
from __future__ import annotations

import os
import termios
import tty
from typing import Callable, Iterable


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
