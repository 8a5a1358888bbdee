"""The bench's one tick (REQ BEN-019, BEN-020): one driver and one loop per rig, the command on the
tick whose tach it answers."""
from __future__ import annotations

import can
import pytest
from rwdither.drivers import cia402 as C
from rwdither.fsw import config
from rwdither.harness import bench

FLIGHT = config.load()


def _frames_by_tick(path: str) -> dict[int, list[int]]:
    """Arbitration ids of the logged frames, grouped by drive tick (the log's mission-time stamps are
    the tick's time plus 1 us per frame already stamped in it)."""
    out: dict[int, list[int]] = {}
    with can.LogReader(path) as reader:
        for msg in reader:
            out.setdefault(int(round(msg.timestamp * 100.0)), []).append(msg.arbitration_id)
    return out


def test_BEN_019_the_rpdo_goes_out_on_the_tick_whose_tpdo_it_answers(tmp_path):
    log = str(tmp_path / "bus.asc")
    r = bench.EmulatedRig(FLIGHT, "can", sensor=False, can_log_path=log)
    r.start()
    try:
        ph = bench.BenchPhase(r, bench._phase_config(FLIGHT, "offset"))
        ph.run(2.0, lambda t, w: 0.02)
        k0, decim = ph._k_start, ph.decim
        assert r.drive.counters["rpdo_rx"] >= 200
    finally:
        r.close()
    sync, tpdo, rpdo = C.COB_SYNC, C.COB_TPDO1 + 5, C.COB_RPDO1 + 5
    ticks = _frames_by_tick(log)
    flight_ticks = [k0 + j * decim for j in range(1, 9)]
    def ids(k: int) -> list[int]:
        return [i for i in ticks[k] if i in (sync, tpdo, rpdo)]
    for k in flight_ticks:
        # the held command for this SYNC, the SYNC, its TPDO, and at once the flight cycle's RPDO
        # computed from that TPDO (for the next SYNC)
        assert ids(k) == [rpdo, sync, tpdo, rpdo], (k, ids(k))
        assert ids(k + 1) == [sync, tpdo], (k + 1, ids(k + 1))     # its RPDO already went
    for k in (flight_ticks[0] + 2, flight_ticks[0] + 7):
        assert ids(k) == [rpdo, sync, tpdo], (k, ids(k))      # between flight cycles: the held command
    # one RPDO a period: the early one replaces the next tick's
    n_sync = sum(ids.count(sync) for ids in ticks.values())
    n_rpdo = sum(ids.count(rpdo) for ids in ticks.values())
    assert abs(n_rpdo - n_sync) <= 2


def test_BEN_020_phases_are_switched_over_one_loop_and_one_tick():
    r = bench.EmulatedRig(FLIGHT, "can", sensor=False)
    r.start()
    try:
        spin = bench.BenchPhase(r, bench._phase_config(FLIGHT, comp=bench.OFF), phase="spin-up")
        bench.spin_to(spin, 2.0)
        session = r.session
        loop, driver = session.loop, session.driver
        last_tick = driver.k
        ramp = bench.BenchPhase(r, bench._phase_config(FLIGHT, "offset"), phase="ramp")
        assert ramp.t() == pytest.approx(driver.t_of(last_tick + 1))
        ramp.run(1.0, lambda t, w: -0.02)
        # the same loop and tick went on: the ramp began on the tick after the spin-up's last
        assert r.session is session and session.loop is loop and session.driver is driver
        assert ramp._k_start == last_tick + 1
        assert ramp.hr[0]["t_s"] == pytest.approx(spin.hr[-1]["t_s"] + 0.01)
        assert loop.cycles == len(spin.records) + len(ramp.records)
        # each phase's flight cycles on its own first tick and every N-th after it
        assert [rec["t_s"] for rec in ramp.records[:3]] == pytest.approx(
            [ramp.hr[0]["t_s"] + j * 0.2 for j in range(3)])
    finally:
        r.close()


def test_BEN_021_a_late_tpdo_at_a_demand_step_is_no_unseen_re_enable():
    """Real time: a TPDO that arrives after the next SYNC went out reports the period before the one it
    is set against; at a step from zero demand its zero torque actual is no anomaly, while zero torque
    under a demand held over two periods still is (``reenabled_unseen``)."""
    from rwdither.drivers.can_decoder import DriveReceiver
    from rwdither.drivers.canopen_wheel import can_params
    rx = DriveReceiver(can_params({}), FLIGHT.tach_format())
    op = C.State.OPERATION_ENABLED
    rx._last_tpdo_state = op
    rx._note_demand(C.CW_ENABLE_OPERATION, 0)
    rx._note_demand(C.CW_ENABLE_OPERATION, 0)
    rx._note_demand(C.CW_ENABLE_OPERATION, 400)      # the step
    rx._note_demand(C.CW_ENABLE_OPERATION, 400)      # ... the late TPDO is set against it
    rx._check_reenabled(op, 0)
    assert rx.counters.get("reenabled_unseen", 0) == 0
    rx._note_demand(C.CW_ENABLE_OPERATION, 400)
    rx._check_reenabled(op, 0)                        # zero torque under a held demand
    assert rx.counters["reenabled_unseen"] == 1
