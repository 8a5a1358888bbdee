"""Rate group on absolute deadlines (REQ SCH-001..003).

Cycle k is due at ``t0 + k * period``. If a cycle overruns past the next deadline, the missed
periods are skipped whole (never run in a burst) and counted as slips; the next cycle runs at the
next future deadline. Works on any ``Clock``: with ``SimClock`` it never sleeps.
"""
from __future__ import annotations

import math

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
