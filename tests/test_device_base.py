"""The one periodic-device base (REQ DEV-001): open / one cycle / close, the base owning the rest."""
from __future__ import annotations

import threading

import pytest
from rwdither.drivers.base import DriverError, PeriodicDevice
from rwdither.fsw.clock import SimClock


class Toy(PeriodicDevice):
    device_name = "toy"

    def __init__(self, clock, period_s=0.01, threaded=False, fail_open=False, fail_every=0, run_for=None,
                 cycle_cost_s=0.0):
        self.counters = {"mine": 0}
        super().__init__(clock, period_s, threaded=threaded)
        self.events: list[str] = []
        self.ts: list[float] = []
        self.fail_open, self.fail_every, self.run_for, self.cost = fail_open, fail_every, run_for, cycle_cost_s
        self.done = threading.Event()

    def _open(self):
        if self.fail_open:
            raise DriverError("toy: cannot open")
        self.events.append("open")

    def _cycle(self, t_s):
        self.ts.append(t_s)
        self.counters["mine"] += 1
        if self.cost:
            self.clock.advance(self.cost)
        if self.run_for is not None and len(self.ts) >= self.run_for:
            self.done.set()
            self._stopping.set()
        if self.fail_every and len(self.ts) % self.fail_every == 0:
            raise OSError("line noise")

    def _close(self):
        self.events.append("close")


def test_DEV_001_lifecycle_idempotent_and_context_manager():
    with Toy(SimClock()) as d:
        d.start()                                  # idempotent
        assert d.running and d.events == ["open"]
        d.cycle_once(0.0)
        d.cycle_once(0.01)
    assert d.events == ["open", "close"] and not d.running
    d.stop()                                       # idempotent, never raises
    assert d.events == ["open", "close"]
    assert d.counters["cycles"] == 2 and d.counters["mine"] == 2 and d.counters["cycle_errors"] == 0


def test_DEV_001_a_failed_open_raises_and_leaves_nothing_running():
    d = Toy(SimClock(), fail_open=True, threaded=True)
    with pytest.raises(DriverError, match="cannot open"):
        d.start()
    assert not d.running and d._threads == []
    d.stop()
    assert d.events == []                          # never opened: nothing to close


def test_DEV_001_a_cycle_that_raises_is_counted_never_raised():
    d = Toy(SimClock(), fail_every=2)
    d.start()
    for k in range(6):
        d.cycle_once(k * 0.01)
    assert d.counters["cycles"] == 6 and d.counters["cycle_errors"] == 3
    d.stop()


def test_DEV_001_own_thread_on_absolute_deadlines_skips_overruns_whole():
    # every cycle costs 2.5 periods of device time: the next two deadlines are missed each time
    clk = SimClock(0.0)
    d = Toy(clk, period_s=0.01, threaded=True, run_for=5, cycle_cost_s=0.025)
    d.start()
    assert d.done.wait(10.0)
    d.stop()
    assert d.ts == pytest.approx([0.0, 0.03, 0.06, 0.09, 0.12])
    assert d.counters["overruns"] == 2 * 4 + 2     # the last cycle's overrun is counted before the stop is seen
    assert d.events == ["open", "close"]


def test_DEV_001_period_must_be_positive():
    with pytest.raises(ValueError, match="period"):
        Toy(SimClock(), period_s=0.0)
