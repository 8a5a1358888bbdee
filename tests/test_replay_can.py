"""Raw CAN logs of an emulated bench session, replayed through the CAN driver (REQ RPL-006).

The log is made by a real bench session: ``tools.bench.EmulatedRig("can")`` (``CanopenWheel``
and ``SimCia402Drive`` on a python-can ``virtual`` bus, lockstep on a ``SimClock``), a
``BenchPhase`` flying the offset + dither flight code at 5 Hz through a torque ramp that takes
the wheel through zero rate, then a drive fault (EMCY 0x2310, statusword FAULT); the driver's
``can_log_path`` has python-can's ``Logger`` write every frame it sends and receives (ASC, BLF).

Time base. A lockstep session runs as fast as the host, so its wall clock says nothing about the
drive cycle; a real bench's wall clock *is* its mission time. In lockstep the driver stamps the
frames it logs with the session's SimClock (``drivers.canopen_wheel._ClockStamp``): every frame
carries the time of the drive cycle it belongs to, plus 1 us for each frame stamped before it at
that time, so the stamps keep the order in which the frames went onto the bus (as a real clock
does; ASC and candump files store microseconds).

Tolerances: tach counts, sign, sequence number, status and verdict, the drive's torque, the
driver's fault, the flight mode, the compensation state and the commands are compared exactly,
cycle by cycle. Times (cycle time, sample times, dither t0) agree to 1 ms, not exactly: the
replay's times are the log's stamps, which carry the tie-break microseconds above (about 0.1 ms
at the first cycle, after the boot's SDO frames), a tenth of the 10 ms drive cycle at most. The replay's
request is the bench's ramp evaluated at the drive cycle's time ``k * 0.01`` (the bench's own
float), so the commands can be compared bit for bit.
"""
from __future__ import annotations

import dataclasses
import json
import uuid
from pathlib import Path

import can
import pytest
from rwdither.drivers import cia402 as C
from rwdither.fsw import config
from rwdither.fsw.interfaces import Mode
from rwdither.ground.logs import read_log
from rwdither.harness import bench
from rwdither.harness.replay import replay_can
from rwdither.tools import cli

FLIGHT = config.load()
CASE = "offset_dither"
RAMP_S = 10.0          # torque ramp through zero rate
FAULT_S = 2.0          # after the drive fault
B2 = FLIGHT.wheel.beta2_nm


def ramp(t_s: float, _rate=None) -> float:
    return -B2 * (0.3 + 1.7 * t_s / RAMP_S)


def replay_ramp(t_s: float) -> float:
    """The bench's request at the drive cycle ``t_s`` falls in (``BenchPhase.t()`` = k * 0.01)."""
    return ramp(round(t_s * 100.0) * 0.01)


@dataclasses.dataclass
class Session:
    log: Path
    records: list
    params: object
    fault: str | None
    fault_history: list
    tpdo_rx: int
    cfg: object


def bench_session(out: Path, suffix: str) -> Session:
    rig = bench.EmulatedRig(FLIGHT, "can", sensor=False, rate_rad_s=0.5)
    log = out / f"bench_can{suffix}"
    rig.backend.params = dataclasses.replace(rig.backend.params, can_log_path=str(log))
    cfg = bench._phase_config(FLIGHT, CASE)
    try:
        rig.start()
        loop = bench.BenchPhase(rig, cfg)
        loop.run(RAMP_S, ramp)
        rig.drive.enter_fault(0x2310)
        loop.run(FAULT_S, ramp)
    finally:
        rig.close()              # stop(): zero torque, disable, the log closed
    w = rig.backend
    return Session(log, loop.records, w.params, w.fault, list(w.fault_history), w.counters["tpdo_rx"], cfg)


@pytest.fixture(scope="module", params=[".asc", ".blf"])
def session(request, tmp_path_factory) -> Session:
    s = bench_session(tmp_path_factory.mktemp("bench_can"), request.param)
    recs = s.records
    # the session did what the comparison needs: through zero rate, into the window, then SAFE
    assert len(recs) == int(round((RAMP_S + FAULT_S) * FLIGHT.controller.rate_hz))
    assert min(r["tach_sign_0"] for r in recs) == 0 and max(r["tach_sign_0"] for r in recs) == 1
    assert any(r["in_window_0"] for r in recs) and s.fault is not None
    assert recs[-1]["mode"] == int(Mode.SAFE) and recs[0]["mode"] == int(Mode.CONTROL)
    return s


EXACT = ["tach_counts_0", "tach_sign_0", "tach_seq_0", "tach_status_0", "tach_verdict_0", "rate_meas_rad_s_0",
         "torque_sensor_nm", "torque_sensor_seq", "torque_sensor_status", "drive_fault_0", "mode", "tach_rejects",
         "in_window_0", "comp_sign_0", "offset_nm_0", "coulomb_nm_0", "viscous_nm_0", "dither_enabled_0",
         "dither_amp_nm_0", "dither_freq_rad_s_0", "enable_0"]
TIMES = ["t_s", "tach_t_s_0", "torque_sensor_t_s", "dither_t0_s_0"]


def assert_same_as_bench(replayed: list, bench_recs: list, *, commands: bool = True) -> None:
    assert len(replayed) == len(bench_recs)
    for k, (r, b) in enumerate(zip(replayed, bench_recs, strict=False)):
        for f in EXACT:
            assert r[f] == b[f], (k, f, r[f], b[f])
        for f in TIMES:
            assert r[f] == pytest.approx(b[f], abs=1e-3), (k, f, r[f], b[f])
        if commands:
            for f in ("request_nm_0", "cmd_torque_nm_0"):
                assert r[f] == b[f], (k, f, r[f], b[f])


def test_RPL_006_bench_can_log_through_the_driver_gives_the_bench_tach_sequence(session):
    """Replayed through the ListenOnlyCanWheel, the log gives the flight code the tach samples
    the bench's flight code saw, at the same cycles; with the bench's request the commands follow,
    and the drive fault reaches the flight code at the same cycle (SAFE). Nothing but the log's
    frames is on the bus: the decoder sent nothing."""
    ch = f"rpl-can-{uuid.uuid4().hex}"
    mon = can.Bus(interface="virtual", channel=ch)
    try:
        run = replay_can(session.log, session.cfg, session.params, channel=ch, request=replay_ramp)
        on_bus = 0
        while mon.recv(0.0) is not None:
            on_bus += 1
    finally:
        mon.shutdown()
    assert on_bus == run.stats.messages
    assert run.complete and run.received == run.stats.messages
    assert_same_as_bench(run.records, session.records)
    w = run.wheel
    assert w.fault == session.fault
    assert [f for _, f in w.fault_history] == [f for _, f in session.fault_history]
    assert w.counters["tpdo_rx"] == session.tpdo_rx and w.counters["emcy"] >= 1
    assert w.counters["malformed"] == 0 and w.counters["unexpected"] == 0
    assert not {"rpdo_tx", "sync_tx", "heartbeat_tx", "send_errors"} & set(w.counters)    # it has no tx path
    assert w.listen_counters["sync"] == run.stats.by_kind["SYNC"] and w.listen_counters["sdo_rx"] > 0
    assert run.emcy_codes == ["0x2310"]
    safe = [r["mode"] == int(Mode.SAFE) for r in run.records]
    assert safe.index(True) == [r["mode"] == int(Mode.SAFE) for r in session.records].index(True)
    # deterministic: a second replay gives identical records
    again = replay_can(session.log, session.cfg, session.params, request=replay_ramp)
    assert again.records == run.records


def test_RPL_006_malformed_and_unknown_frames_are_counted_not_fatal(session, tmp_path):
    """The bench log with bad frames inserted between drive cycles, written as a candump .log:
    each is counted by the driver (malformed or unexpected), none stops the replay, and the
    tach sequence is still the bench's."""
    msgs = list(can.LogReader(str(session.log)))
    bad = [(2.005, C.COB_TPDO1 + 5, b"\x27\x00\x01", False),        # TPDO1 with 3 bytes
           (3.505, 0x3FF, b"\x01\x02", False),                       # no CANopen service of ours
           (4.505, C.COB_EMCY + 5, b"\x10\x23", False),              # EMCY with 2 bytes
           (5.005, 0x1ABCDE, b"\x00" * 8, True),                     # extended id
           (6.505, C.COB_HEARTBEAT + 5, b"", False)]                 # heartbeat without state
    t0 = msgs[0].timestamp
    for t, cob, data, ext in bad:
        msgs.append(can.Message(timestamp=t0 + t, arbitration_id=cob, data=data, is_extended_id=ext))
    msgs.sort(key=lambda m: m.timestamp)
    p = tmp_path / "bench_can_bad.log"
    with can.Logger(str(p)) as lg:
        for m in msgs:
            lg.on_message_received(m)
    run = replay_can(p, session.cfg, session.params, request=replay_ramp)
    assert run.complete and run.received == len(msgs)
    c = run.wheel.counters
    assert c["malformed"] == 3 and c["unexpected"] == 2
    assert run.wheel.fault == session.fault           # one bad frame a second is counted, not a fault
    assert_same_as_bench(run.records, session.records)


def test_RPL_006_bench_can_log_cli(session, tmp_path, capsys):
    """``rwdither replay LOG --json``: the summary keys; the flight code's records (request 0 here:
    a raw CAN log holds no request) are written with --out and replay bit for bit themselves."""
    out = tmp_path / "out"
    rc = cli.main(["replay", str(session.log), "--json", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = json.loads(cap.out)
    assert {"log", "kind", "channel", "messages", "received", "complete", "first_timestamp_s", "last_timestamp_s",
            "by_kind", "wall_s", "node_id", "decoded", "tach_samples", "tach_rate_min_rad_s", "tach_rate_max_rad_s",
            "target_torque_max_abs_nm", "emcy_codes", "cycles"} <= set(res)
    assert res["complete"] and res["messages"] == res["received"]
    assert res["cycles"] == len(session.records) and res["decoded"]["tpdo1"] == session.tpdo_rx
    assert res["drive_fault"] == session.fault and res["emcy_codes"] == ["0x2310"] and res["warnings"] == []
    safe_bench = next(k for k, r in enumerate(session.records) if r["mode"] == int(Mode.SAFE))
    assert res["safe_from_cycle"] == safe_bench
    ld = read_log(res["output_log"])
    assert ld.n_records == len(session.records) and ld.meta["attitude"] is False
    assert list(ld["tach_counts_0"]) == [r["tach_counts_0"] for r in session.records]
    assert set(ld["request_nm_0"].tolist()) == {0.0}
    rc = cli.main(["replay", res["output_log"], "--diff", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["differences"] == 0 and d["cycles"] == len(session.records)
