"""Rate group on absolute deadlines (REQ SCH-001..003).

Cycle k is due at ``t0 + k * period``. If a cycle overruns past the next deadline, the missed
periods are skipped whole (never run in a burst) and counted as slips; the next cycle runs at the
next future deadline. Works on any ``Clock``: with ``SimClock`` it never sleeps.
"""
from __future__ import annotations

import math
from collections.abc import Callable

from rwdither.fsw.clock import Clock


class RateGroup:
    def __init__(self, clock: Clock, rate_hz: float, t0_s: float | None = None) -> None:
        if not (rate_hz > 0):
            raise ValueError("rate_hz must be > 0")
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self.t0_s = clock.now_s() if t0_s is None else t0_s
        self.k = -1          # index of the last cycle started
        self.slips = 0       # periods skipped because a cycle overran
        self.max_lag_s = 0.0
        self.lag_s = 0.0     # how late the last cycle started past its deadline

    def deadline_s(self, k: int) -> float:
        return self.t0_s + k * self.period_s

    def wait_next(self) -> tuple[int, float]:
        """Block until the next due cycle; -> (k, its absolute deadline t_k)."""
        k = self.k + 1
        clock = self.clock
        now = clock.now_s()
        t_k = self.t0_s + k * self.period_s          # deadline_s(k), computed once
        if now > t_k + 1e-9 and self.k >= 0:
            # overran: the first deadline at or after now
            k_due = int(math.ceil((now - self.t0_s) / self.period_s - 1e-9))
            self.slips += max(0, k_due - k)
            if k_due > k:
                k = k_due
                t_k = self.t0_s + k * self.period_s
        clock.sleep_until(t_k)
        lag = clock.now_s() - t_k
        self.lag_s = lag
        if lag > self.max_lag_s:
            self.max_lag_s = lag
        self.k = k
        return k, t_k


class RateGroupDriver:
    """One tick source divided down to rate groups (REQ SCH-004), after F Prime's ``Svc/RateGroupDriver``.

    Tick ``k`` is due at ``t0 + k / tick_hz`` on a ``RateGroup`` at the tick rate (absolute deadlines;
    an overrun skips whole ticks, never bursts). Each member is called on the ticks where
    ``(k - offset) % divider == 0``, in the order the members were added, with ``(k, t_k)``; ``align``
    moves a member's offset (a bench phase starts its flight cycle on its first tick) and ``enable``
    switches it on or off. A member whose tick fell among the skipped ones runs late, once, on the
    tick that ends the overrun (its schedule stays where it was); any more of its cycles the overrun
    covered are its slips (``slips(name)``), the count a 2-5 Hz flight cycle logs. The same code runs in lockstep
    (a ``SimClock``: nothing ever sleeps or slips) and in real time (a ``MonotonicClock`` on the one
    real-time thread).
    """

    def __init__(self, clock: Clock, tick_hz: float, t0_s: float | None = None) -> None:
        self.rate_group = RateGroup(clock, tick_hz, t0_s=t0_s)
        self.period_s = self.rate_group.period_s
        self._members: list[_Member] = []
        self._by_name: dict[str, _Member] = {}

    def add(self, name: str, fn: Callable[[int, float], None], divider: int = 1) -> None:
        """Call ``fn(k, t_k)`` every ``divider``-th tick (k = 0, divider, 2 divider, ...)."""
        if divider < 1 or int(divider) != divider:
            raise ValueError(f"{name}: divider must be a whole number >= 1, got {divider!r}")
        if name in self._by_name:
            raise ValueError(f"{name}: a member of that name is already driven")
        m = _Member(name, int(divider), fn)
        self._members.append(m)
        self._by_name[name] = m

    def align(self, name: str, k: int, divider: int | None = None) -> None:
        """Member ``name`` runs on tick ``k`` and every ``divider``-th tick after it (a new divider
        if given: a phase flying another control rate)."""
        m = self._by_name[name]
        if divider is not None:
            if divider < 1 or int(divider) != divider:
                raise ValueError(f"{name}: divider must be a whole number >= 1, got {divider!r}")
            m.divider = int(divider)
        m.offset = k % m.divider

    def enable(self, name: str, on: bool = True) -> None:
        self._by_name[name].enabled = on

    def slips(self, name: str) -> int:
        """Cycles of member ``name`` skipped (while enabled) because a tick overran."""
        return self._by_name[name].slips

    @property
    def k(self) -> int:
        """The last tick started (-1 before the first)."""
        return self.rate_group.k

    @property
    def lag_s(self) -> float:
        """How late the last tick started past its deadline."""
        return self.rate_group.lag_s

    def t_of(self, k: int) -> float:
        return self.rate_group.deadline_s(k)

    def tick(self) -> tuple[int, float]:
        """Wait for the next due tick and run its members; -> (k, t_k)."""
        rg = self.rate_group
        k_prev = rg.k
        k, t_k = rg.wait_next()
        skipped = k > k_prev + 1              # ticks k_prev+1 .. k-1 were skipped
        for m in self._members:
            if not m.enabled:
                continue
            due = (k - m.offset) % m.divider == 0
            if skipped:
                missed = (k - 1 - m.offset) // m.divider - (k_prev - m.offset) // m.divider
                if missed and not due:
                    # its cycle fell among the skipped ticks: it runs late, on this tick, once
                    missed -= 1
                    due = True
                m.slips += missed
            if due:
                m.fn(k, t_k)
        return k, t_k


class _Member:
    __slots__ = ("name", "divider", "fn", "offset", "enabled", "slips")

    def __init__(self, name: str, divider: int, fn: Callable[[int, float], None]) -> None:
        self.name, self.divider, self.fn = name, divider, fn
        self.offset = 0
        self.enabled = True
        self.slips = 0
