"""Clocks. Nothing else in the flight code reads the OS clock.

``SimClock`` advances only when told (lockstep simulation, replay, tests); ``MonotonicClock`` is
the bench clock, mission time = seconds since the clock was created.
"""
from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_s(self) -> float: ...

    def sleep_until(self, t_s: float) -> None: ...


class SimClock:
    """A clock that jumps: ``sleep_until`` sets the time (never goes backward)."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self._t_s = float(t0_s)

    def now_s(self) -> float:
        return self._t_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError("SimClock cannot run backward")
        self._t_s += dt_s

    def sleep_until(self, t_s: float) -> None:
        if t_s > self._t_s:
            self._t_s = float(t_s)


class MonotonicClock:
    """Wall-clock mission time from ``time.monotonic``; ``t = 0`` at construction."""

    def __init__(self) -> None:
        self._origin = time.monotonic()

    def now_s(self) -> float:
        return time.monotonic() - self._origin

    def sleep_until(self, t_s: float) -> None:
        dt = t_s - self.now_s()
        if dt > 0:
            time.sleep(dt)
