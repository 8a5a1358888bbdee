"""One tick source divided down to rate groups (REQ SCH-004)."""
from __future__ import annotations

import pytest
from rwdither.fsw.clock import SimClock
from rwdither.fsw.scheduler import RateGroupDriver


def test_SCH_004_members_run_on_their_divided_ticks_in_order():
    clk = SimClock(0.0)
    drv = RateGroupDriver(clk, 100.0, t0_s=0.0)
    calls: list[tuple[str, int, float]] = []
    drv.add("device", lambda k, t: calls.append(("device", k, t)))
    drv.add("flight", lambda k, t: calls.append(("flight", k, t)), divider=20)
    drv.add("record", lambda k, t: calls.append(("record", k, t)))
    for _ in range(41):
        drv.tick()
    flight = [(k, t) for n, k, t in calls if n == "flight"]
    assert flight == [(0, 0.0), (20, pytest.approx(0.2)), (40, pytest.approx(0.4))]
    assert sum(1 for n, _, _ in calls if n == "device") == 41
    # within a tick: the members in the order they were added
    assert [n for n, k, _ in calls if k == 20] == ["device", "flight", "record"]
    assert drv.slips("flight") == 0 and drv.slips("device") == 0


def test_SCH_004_an_overrun_skips_whole_ticks_and_counts_each_members_missed_cycles():
    clk = SimClock(0.0)
    drv = RateGroupDriver(clk, 100.0, t0_s=0.0)
    seen: dict[str, list[int]] = {"device": [], "flight": []}
    drv.add("device", lambda k, t: seen["device"].append(k))
    drv.add("flight", lambda k, t: seen["flight"].append(k), divider=20)
    for _ in range(15):
        drv.tick()                       # ticks 0..14
    clk.advance(0.105)                   # tick 14 overran to 0.245: ticks 15..24 are missed
    k, t = drv.tick()
    assert (k, t) == (25, pytest.approx(0.25))
    assert drv.slips("device") == 10     # 15..24
    # tick 20 was the flight cycle's: it runs late, on tick 25, and its schedule stays (40, 60, ...)
    assert seen["flight"] == [0, 25] and drv.slips("flight") == 0 and seen["device"][-1] == 25
    for _ in range(15):
        drv.tick()
    assert seen["flight"] == [0, 25, 40]
    clk.advance(0.45)                    # tick 40 overran to 0.85: 41..84 skipped, flight's 60 and 80 in them
    drv.tick()
    assert seen["flight"] == [0, 25, 40, 85] and drv.slips("flight") == 1


def test_SCH_004_a_member_aligned_to_a_phase_start_and_switched_off():
    clk = SimClock(0.0)
    drv = RateGroupDriver(clk, 100.0, t0_s=0.0)
    seen: list[int] = []
    drv.add("flight", lambda k, t: seen.append(k), divider=4)
    for _ in range(7):
        drv.tick()                       # 0, 4
    drv.align("flight", 7)               # a phase starting on tick 7
    for _ in range(9):
        drv.tick()                       # 7 .. 15
    assert seen == [0, 4, 7, 11, 15]
    drv.enable("flight", False)
    clk.advance(0.1)                     # an overrun while off is no slip of it
    drv.tick()
    assert seen == [0, 4, 7, 11, 15] and drv.slips("flight") == 0
    assert drv.t_of(drv.k) == pytest.approx(drv.k * 0.01)


def test_SCH_004_dividers_are_whole_and_names_unique():
    drv = RateGroupDriver(SimClock(0.0), 50.0)
    with pytest.raises(ValueError, match="divider"):
        drv.add("x", lambda k, t: None, divider=0)
    drv.add("x", lambda k, t: None)
    with pytest.raises(ValueError, match="already"):
        drv.add("x", lambda k, t: None)
