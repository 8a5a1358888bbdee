"""drivers/can_decoder: the listen-only decoder fed hand-built frames one by one, and its bus
wrapper, which cannot send.

Golden frames are written out byte by byte (little endian, the PDO map of docs/bench_can.md);
the decoder runs on ``can_params()``: node 5, master node 1, rated torque 0.5 N-m, velocity in
rpm x 100, TPDO timeout 0.05 s, heartbeat timeout 0.35 s.
"""
from __future__ import annotations

import dataclasses
import math
import uuid

import can
import pytest
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError
from rwdither.drivers.can_decoder import CanFrameDecoder, DriveReceiver, ListenOnlyCanWheel, ReceiveOnlyBus
from rwdither.drivers.canopen_wheel import CanopenWheel, can_params
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import SampleStatus

FMT = config.load().tach_format()
P = can_params()
NODE, MASTER = P.node_id, P.master_node_id


def frame(t_s: float, cob: int, data: str | bytes = b"", **kw) -> can.Message:
    data = bytes.fromhex(data) if isinstance(data, str) else data
    return can.Message(timestamp=t_s, arbitration_id=cob, data=data, is_extended_id=kw.pop("ext", False), **kw)


def sync(t_s: float) -> can.Message:
    return frame(t_s, 0x080)


def tpdo(t_s: float, hexdata: str) -> can.Message:
    return frame(t_s, 0x185, hexdata)


def decoder(**kw) -> CanFrameDecoder:
    return CanFrameDecoder(P, FMT, **kw)


def test_params_and_node_ids_of_the_goldens():
    assert (NODE, MASTER, P.rated_torque_nm, P.velocity_unit, P.velocity_scale) == (5, 1, 0.5, "rpm", 100.0)


def test_golden_tpdo1_after_sync():
    """SYNC at 1.0 s, then TPDO1 statusword 0x0037, velocity +1000 (10 rpm), torque +20 per mille."""
    d = decoder()
    seen = []
    d.on_sample = lambda tach, torque: seen.append((tach, torque))
    d.feed(sync(1.0))
    d.feed(tpdo(1.0004, "3700 e8030000 1400"))
    assert d.counters["tpdo_rx"] == 1 and d.listen_counters["sync"] == 1
    assert d.drive_state == C.State.OPERATION_ENABLED
    assert d.drive_rate_rad_s == pytest.approx(10.0 * 2.0 * math.pi / 60.0)
    tach = d.read_tach()
    assert tach.t_s == 1.0                                 # the SYNC's time, not the TPDO's
    assert (tach.counts, tach.sign) == FMT.encode(math.pi / 3.0)
    assert tach.seq == 1 and tach.status == SampleStatus.OK
    tq = d.read_drive_torque()
    assert tq.torque_nm == pytest.approx(0.010) and tq.seq == 1 and tq.status == SampleStatus.OK
    assert len(seen) == 1 and seen[0][0] == tach and seen[0][1] == tq
    assert d.fault is None and d.counters["malformed"] == 0 and d.counters["unexpected"] == 0


def test_golden_tpdo1_negative_velocity_and_torque():
    """Velocity -1000 (0xFFFFFC18), torque -20 per mille (0xFFEC): the signed fields."""
    d = decoder()
    d.feed(sync(0.0))
    d.feed(tpdo(0.0001, "3700 18fcffff ecff"))
    assert d.drive_rate_rad_s == pytest.approx(-math.pi / 3.0)
    assert (d.read_tach().counts, d.read_tach().sign) == FMT.encode(-math.pi / 3.0)
    assert d.read_drive_torque().torque_nm == pytest.approx(-0.010)


def test_tpdo1_samples_age_into_timeout():
    d = decoder()
    d.feed(sync(0.0))
    d.feed(tpdo(0.0001, "3700 00000000 0000"))
    d.feed(frame(0.2, 0x705, "05"))                       # later traffic moves mission time on
    assert d.read_tach().status == SampleStatus.TIMEOUT
    assert d.read_drive_torque().status == SampleStatus.TIMEOUT


def test_no_sample_yet_reads_timeout():
    d = decoder()
    assert d.read_tach().status == SampleStatus.TIMEOUT and d.read_drive_torque() is None


def test_golden_rpdo1_target_torque():
    """RPDO1 controlword 0x000F (ENABLE OPERATION), target -28 per mille of 0.5 N-m = -0.014 N-m."""
    d = decoder()
    targets = []
    d.on_target = lambda t, cw, nm: targets.append((t, cw, nm))
    d.feed(frame(0.5, 0x205, "0f00 e4ff"))
    assert d.listen_counters["rpdo"] == 1
    assert d.last_target == (0.5, C.CW_ENABLE_OPERATION, pytest.approx(-0.014))
    assert targets == [d.last_target]
    assert d.counters["unexpected"] == 0 and d.counters["malformed"] == 0


def test_informational_emcy_is_counted_not_a_fault_as_live():
    """``can.emcy_informational`` classes an EMCY in the listen-only decoder as in the live driver:
    a replayed log with a configured informational EMCY (here 0x42xx, temperature) is no fault;
    an EMCY outside the list still is."""
    d = CanFrameDecoder(dataclasses.replace(P, emcy_informational="0x42xx"), FMT)
    d.feed(frame(0.1, 0x080 + NODE, "1042080000000000"))      # 0x4210, error register 0x08
    assert d.fault is None and d.counters["emcy"] == 1 and d.counters["emcy_info"] == 1
    d.feed(frame(0.2, 0x080 + NODE, "1023010000000000"))      # 0x2310: not in the list
    assert d.fault == "emcy:0x2310" and d.counters["emcy_info"] == 1


def test_golden_emcy_faults_and_error_reset_does_not():
    d = decoder()
    d.feed(frame(0.1, 0x085, "0000 00 0000000000"))       # error reset
    assert d.fault is None and d.counters["emcy"] == 1
    d.feed(frame(0.2, 0x085, "1023 01 0000000000"))       # 0x2310 continuous over-current, generic error
    assert d.fault == "emcy:0x2310" and d.fault_history == [(0.2, "emcy:0x2310")]
    assert d.counters["emcy"] == 2 and d.emcy_counts == {0x0000: 1, 0x2310: 1}


def test_golden_heartbeats():
    """The drive's heartbeat: state byte (toggle bit ignored); a reset or a state other than
    operational is a fault once the master cycles (after the first SYNC)."""
    d = decoder()
    d.feed(frame(0.0, 0x705, "00"))                       # boot-up before any cycle: not a fault
    d.feed(frame(0.01, 0x705, "7f"))                      # pre-operational
    assert d.counters["heartbeat_rx"] == 2 and d.fault is None
    d.feed(sync(0.02))
    d.feed(frame(0.03, 0x705, "85"))                      # operational with the toggle bit set
    assert d.fault is None and d.counters["heartbeat_rx"] == 3
    d.feed(frame(0.04, 0x705, "00"))
    assert d.fault == "drive_reset"
    d2 = decoder()
    d2.feed(sync(0.0))
    d2.feed(frame(0.01, 0x705, "04"))                     # stopped
    assert d2.fault == "drive_not_operational"


def test_master_traffic_is_counted_not_unexpected():
    d = decoder()
    for m in (frame(0.0, 0x000, "8005"),                   # NMT enter pre-operational, node 5
              frame(0.001, 0x605, "4000100000000000"),     # SDO upload request 0x1000
              frame(0.002, 0x585, "4300100092010200"),     # its response
              frame(0.003, 0x701, "05"),                   # the master's heartbeat
              sync(0.004)):
        d.feed(m)
    assert d.listen_counters == {"sync": 1, "rpdo": 0, "nmt": 1, "sdo_rx": 1, "sdo_tx": 1, "master_heartbeat": 1,
                                 "other_nodes": 0}
    assert d.counters["unexpected"] == 0 and d.counters["malformed"] == 0 and d.fault is None


def test_sync_supervision_tpdo_timeout_and_heartbeat_lost():
    d = decoder()
    d.feed(sync(0.0))
    d.feed(tpdo(0.0001, "3700 00000000 0000"))
    d.feed(frame(0.0002, 0x705, "05"))
    d.feed(sync(0.04))                                    # TPDO 0.04 s old: within 0.05 s
    assert d.fault is None
    d.feed(sync(0.06))
    assert d.fault == "tpdo_timeout" and d.counters["tpdo_timeouts"] == 1
    d.feed(sync(0.4))                                     # heartbeat 0.4 s old: beyond 0.35 s
    assert d.counters["heartbeat_lost"] == 1
    assert [r for _, r in d.fault_history] == ["tpdo_timeout", "heartbeat_lost"]
    d.feed(sync(0.5))                                     # a persisting condition is reported once
    assert d.counters["tpdo_timeouts"] == 1 and len(d.fault_history) == 2


def test_drive_fault_and_drive_disabled_from_the_statusword():
    d = decoder()
    d.feed(sync(0.0))
    d.feed(tpdo(0.0001, "0800 00000000 0000"))            # FAULT
    assert d.fault == "drive_fault" and d.read_tach().status == SampleStatus.ERROR
    d2 = decoder()
    d2.feed(sync(0.0))
    d2.feed(tpdo(0.0001, "4000 00000000 0000"))           # SWITCH ON DISABLED by itself
    assert d2.fault == "drive_disabled"


def test_master_disabling_the_drive_ends_the_cycling():
    """After an RPDO1 with SHUTDOWN (the master's stop()), the drive leaving OPERATION ENABLED is no fault."""
    d = decoder()
    d.feed(sync(0.0))
    d.feed(frame(0.0001, 0x205, "0600 0000"))
    d.feed(sync(0.01))
    d.feed(tpdo(0.0101, "2100 00000000 0000"))            # READY TO SWITCH ON
    assert d.fault is None and d.drive_state == C.State.READY_TO_SWITCH_ON


@pytest.mark.parametrize("what,msg", [
    ("TPDO1", frame(0.0, 0x185, "270001")),
    ("RPDO1", frame(0.0, 0x205, "0f0000")),
    ("EMCY", frame(0.0, 0x085, "1023")),
    ("heartbeat", frame(0.0, 0x705, b"")),
    ("master heartbeat", frame(0.0, 0x701, "0505")),
    ("TPDO1 of 7 bytes", frame(0.0, 0x185, "37000000000000")),
    ("RPDO1 of 5 bytes", frame(0.0, 0x205, "0f00000000")),
])
def test_malformed_frame_of_each_kind_is_counted(what, msg):
    d = decoder()
    d.feed(msg)
    assert d.counters["malformed"] == 1, what
    assert d.counters["tpdo_rx"] == 0 and d.counters["emcy"] == 0 and d.counters["heartbeat_rx"] == 0
    assert d.listen_counters["rpdo"] == 0 and d.listen_counters["master_heartbeat"] == 0
    assert d.fault is None and d.last_target is None and d.read_drive_torque() is None


def test_malformed_density_is_a_fault():
    d = decoder(malformed_limit=3)
    for k in range(2):
        d.feed(frame(2.0 * k, 0x185, "27"))               # two, two seconds apart: counted only
    assert d.counters["malformed"] == 2 and d.fault is None
    for k in range(3):
        d.feed(frame(10.0 + 0.1 * k, 0x185, "27"))
    assert d.fault == "malformed_frames"


@pytest.mark.parametrize("msg,counter", [
    (frame(0.0, 0x3FF, "0102"), "unexpected"),                            # no service of ours
    (frame(0.0, 0x186, "3700000000000000"), "unexpected"),                # another node's TPDO1
    (frame(0.0, 0x1ABCDE, "00" * 8, ext=True), "unexpected"),             # extended id
    (frame(0.0, 0x080, b"", is_remote_frame=True), "unexpected"),         # remote frame on SYNC
    (frame(0.0, 0x000, b"", is_error_frame=True), "error_frames"),
])
def test_unexpected_and_error_frames_are_counted(msg, counter):
    d = decoder()
    d.feed(msg)
    assert d.counters[counter] == 1
    assert sum(d.listen_counters.values()) == 0 and d.counters["malformed"] == 0 and d.fault is None


def test_unexpected_density_is_a_fault():
    d = decoder(unexpected_limit=4)
    for k in range(4):
        d.feed(frame(0.1 * k, 0x3FF, "00"))
    assert d.counters["unexpected"] == 4 and d.fault == "unexpected_frames"


def test_feed_never_raises():
    d = decoder()

    def boom(*_a):
        raise RuntimeError("listener bug")
    d.on_sample = boom
    d.feed(sync(0.0))
    d.feed(tpdo(0.0001, "3700 00000000 0000"))
    assert d.counters["malformed"] == 1 and d.counters["tpdo_rx"] == 1


def test_rated_torque_is_required():
    with pytest.raises(DriverError, match="rated_torque_nm"):
        CanFrameDecoder(dataclasses.replace(P, rated_torque_nm=0.0), FMT)


def test_the_decoder_has_no_way_to_send():
    d = decoder()
    assert not any(isinstance(v, can.BusABC) for v in vars(d).values())
    assert not any(hasattr(d, name) for name in ("send", "_tx", "cycle_once", "bus", "_network"))


def test_the_driver_has_no_listen_only_mode():
    assert issubclass(CanopenWheel, DriveReceiver)
    with pytest.raises(TypeError):
        CanopenWheel(P, FMT, SimClock(), threaded=False, listen_only=True)


def test_receive_only_bus_refuses_to_send_and_receives():
    ch = f"dec-{uuid.uuid4().hex}"
    inner = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        ro = ReceiveOnlyBus(inner)
        with pytest.raises(can.CanOperationError):
            ro.send(sync(0.0))
        with pytest.raises(can.CanOperationError):
            ro.send_periodic(sync(0.0), 0.01)
        assert peer.recv(0.05) is None                    # nothing reached the bus
        peer.send(frame(0.0, 0x185, "3700000000000000"))
        got = ro.recv(1.0)
        assert got is not None and got.arbitration_id == 0x185
        ro.shutdown()
        inner.send(sync(0.0))                             # not its own bus: left open
        assert peer.recv(1.0) is not None
    finally:
        inner.shutdown()
        peer.shutdown()


@pytest.mark.parametrize("given_bus", [False, True])
def test_listen_only_wheel_on_a_bus_decodes_and_sends_nothing(given_bus):
    ch = f"dec-{uuid.uuid4().hex}"
    params = dataclasses.replace(P, interface="virtual", channel=ch)
    sender = can.Bus(interface="virtual", channel=ch, receive_own_messages=False, preserve_timestamps=True)
    monitor = can.Bus(interface="virtual", channel=ch)
    own = can.Bus(interface="virtual", channel=ch, receive_own_messages=False) if given_bus else None
    w = ListenOnlyCanWheel(params, FMT, SimClock(0.0), bus=own)
    try:
        assert all(isinstance(v, ReceiveOnlyBus) for v in vars(w).values() if isinstance(v, can.BusABC))
        w.start()
        frames = [sync(1.0), tpdo(1.0004, "3700 e8030000 1400"), frame(1.0008, 0x205, "0f00 e4ff"),
                  frame(1.001, 0x085, "1023 01 0000000000")]
        for m in frames:
            sender.send(m)
        assert w.wait_frames(len(frames), 5.0) and w.frames_seen == len(frames)
        with pytest.raises(can.CanOperationError):
            w.bus.send(sync(2.0))
        w.write_command(object())                         # kept, not sent
        assert w.counters["commands"] == 1
        assert w.read_tach().t_s == 1.0 and w.read_tach().seq == 1
        assert w.last_target == (pytest.approx(1.0008), C.CW_ENABLE_OPERATION, pytest.approx(-0.014))
        assert w.fault == "emcy:0x2310"
        w.stop()
        if own is not None:                               # a given bus stays open, and serves a restart
            w.start()
            sender.send(sync(3.0))
            assert w.wait_frames(1, 5.0) and w.listen_counters["sync"] == 2
            frames.append(sync(3.0))
    finally:
        w.stop()
        w.stop()                                          # idempotent
        seen = []
        while (m := monitor.recv(0.05)) is not None:
            seen.append(m)
        for b in (sender, monitor) + ((own,) if own is not None else ()):
            b.shutdown()
    assert [(m.arbitration_id, bytes(m.data)) for m in seen] == [(m.arbitration_id, bytes(m.data)) for m in frames]
