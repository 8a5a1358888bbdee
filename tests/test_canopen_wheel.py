"""CanopenWheel against SimCia402Drive on python-can ``virtual`` buses, one process.

Every test has its own channel. A third bus on the channel sniffs the wire (RPDOs are decoded
from it, never from the driver's own state). Lockstep cycles are at 100 Hz mission time.
"""
from __future__ import annotations

import math
import struct
import time
import uuid

import can
import canopen
import pytest
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError, WheelBackend
from rwdither.drivers.canopen_wheel import CanBusParams, CanopenWheel, can_params
from rwdither.fsw import config
from rwdither.fsw.clock import MonotonicClock, SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import SampleStatus, WheelCommand
from rwdither.sim.cia402_drive import SimCia402Drive
from rwdither.sim.wheel import WheelModel

canopen.Network.NOTIFIER_CYCLE = 0.01
CFG = config.load()
NODE = 5
HZ = 100.0
DT = 1.0 / HZ


def _bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)


class Rig:
    def __init__(self, channel: str, threaded: bool = False, **over):
        self.channel = channel
        self.drive_bus = _bus(channel)
        self.sniff = _bus(channel)
        self.inject = _bus(channel)
        self.drive = SimCia402Drive(self.drive_bus, NODE, CFG.wheel, cycle_hz=HZ,
                                    velocity_unit=over.pop("velocity_unit", "rpm"),
                                    velocity_scale=over.pop("velocity_scale", 100.0))
        self.drive.start()
        self.params = can_params({"channel": channel, "node_id": NODE, **over})
        self.clock = MonotonicClock() if threaded else SimClock()
        self.wheel = CanopenWheel(self.params, CFG.tach_format(), self.clock, threaded=threaded)
        self.k = 0
        self.frames: list[can.Message] = []

    def run(self, n: int, until=None) -> int:
        """n lockstep cycles (stop early when ``until()``); returns cycles run."""
        for i in range(n):
            self.wheel.cycle_once(self.k * DT)
            self.k += 1
            if until is not None and until():
                return i + 1
        return n

    def drain(self) -> list[can.Message]:
        while (m := self.sniff.recv(timeout=0.0)) is not None:
            self.frames.append(m)
        return self.frames

    def rpdos(self) -> list[tuple[int, int]]:
        return [struct.unpack("<Hh", bytes(m.data)) for m in self.drain()
                if m.arbitration_id == C.COB_RPDO1 + NODE]

    def close(self):
        try:
            self.wheel.stop()
        finally:
            self.drive.stop()
            for b in (self.drive_bus, self.sniff, self.inject):
                b.shutdown()


@pytest.fixture
def make_rig():
    rigs = []

    def make(threaded=False, start=True, **over):
        # trailing digits on purpose: python-can derives a BLF channel number from them
        r = Rig(f"cw-{uuid.uuid4().hex[:10]}-4294967296", threaded, **over)
        rigs.append(r)
        if start:
            r.wheel.start()
        return r
    yield make
    for r in rigs:
        r.close()


def test_is_a_wheel_backend(make_rig):
    assert isinstance(make_rig(start=False).wheel, WheelBackend)


def test_boot_reaches_operation_enabled(make_rig):
    r = make_rig()
    d = r.drive
    assert d.state == C.State.OPERATION_ENABLED
    assert d.nmt_state == C.NMT_OPERATIONAL
    assert d._load(C.MODES_OF_OPERATION_DISPLAY) == C.MODE_CYCLIC_SYNC_TORQUE
    assert d._load(C.CYCLE_PERIOD) == 10_000
    assert d._load(C.HEARTBEAT_PRODUCER) == 100
    assert d._load(C.HEARTBEAT_CONSUMER, 1) == (1 << 16) | 350
    assert d._load(C.MAX_TORQUE) == 1000
    assert r.wheel.rated_torque_nm == pytest.approx(0.5)
    r.run(5)
    assert r.wheel.drive_state == C.State.OPERATION_ENABLED
    assert r.wheel.fault is None
    assert r.wheel.counters["tpdo_rx"] == 5


def test_boot_with_profile_torque_mode(make_rig):
    r = make_rig(mode="tq")
    assert r.drive._load(C.MODES_OF_OPERATION_DISPLAY) == C.MODE_PROFILE_TORQUE
    r.wheel.write_command(WheelCommand(0.0, 0.1, 1))
    r.run(3)
    assert r.drive.applied_torque_nm == pytest.approx(0.1)


def test_boot_resets_a_faulted_drive(make_rig):
    r = make_rig(start=False)
    r.drive.enter_fault(0x2310, emcy=False)
    r.wheel.start()
    assert r.drive.state == C.State.OPERATION_ENABLED
    r.run(3)
    assert r.wheel.fault is None


def test_boot_fails_cleanly_without_drive(make_rig):
    r = make_rig(start=False)
    r.drive.stop()
    t0 = time.monotonic()
    with pytest.raises(DriverError) as e:
        r.wheel.start()
    assert time.monotonic() - t0 < 3.0
    assert e.value.__cause__ is not None
    assert r.wheel.counters["sdo_errors"] >= 1
    r.wheel.stop()                                    # safe after a failed start


def test_boot_rejects_rated_torque_mismatch(make_rig):
    r = make_rig(start=False, rated_torque_nm=0.3, torque_limit_nm=0.3)
    with pytest.raises(DriverError, match="rated torque"):
        r.wheel.start()


def _expected_permille(cmd: WheelCommand, t_s: float, limit: float, rated: float) -> int:
    tq = cmd.torque_nm + cmd.electronics_dither_nm(t_s)
    tq = max(-limit, min(limit, tq))
    return C.torque_nm_to_permille(tq, rated)


def test_lockstep_cycles_spin_wheel_as_wheel_model_predicts(make_rig):
    """Held 0.05 N-m setpoint plus 0.014 N-m electronics dither at 22 rad/s, 3 s at 100 Hz.

    The drive applies the per-mille torque of cycle k over [t_k, t_k+1). A direct WheelModel
    run with the same (per-mille) torque profile must give the same rate to 1e-12 rad/s; the
    velocity actual on the wire agrees to its resolution (0.01 rpm) and the tach word to 1 LSB.
    """
    r = make_rig()
    cmd = WheelCommand(0.0, 0.05, 1, dither_enabled=True, dither_amplitude_nm=0.014,
                       dither_freq_rad_s=22.0, dither_t0_s=0.0)
    r.wheel.write_command(cmd)
    model = WheelModel(CFG.wheel, 0.0, 1e-3)
    rated, lim = 0.5, r.params.torque_limit_nm
    fmt = CFG.tach_format()
    vel_res = 0.01 * 2 * math.pi / 60.0
    for k in range(300):
        r.run(1)
        # after cycle k the drive has integrated periods 0..k-1
        assert r.drive.wheel.rate_rad_s == pytest.approx(model.rate_rad_s, abs=1e-12)
        assert r.wheel.drive_rate_rad_s == pytest.approx(model.rate_rad_s, abs=vel_res / 2 + 1e-12)
        tach = r.wheel.read_tach()
        assert tach.seq == k + 1 and tach.status == SampleStatus.OK and tach.t_s == pytest.approx(k * DT)
        assert abs(tach.counts - fmt.encode(model.rate_rad_s)[0]) <= 1
        model.advance(DT, C.permille_to_torque_nm(_expected_permille(cmd, k * DT, lim, rated), rated))
    assert model.rate_rad_s > 1.5                      # it really spun (0.05 N-m for 3 s, against friction)
    wire = [pm for _cw, pm in r.rpdos()]
    assert wire[:300] == [_expected_permille(cmd, k * DT, lim, rated) for k in range(300)]
    tq = r.wheel.read_drive_torque()
    assert tq is not None and tq.torque_nm == pytest.approx(
        C.permille_to_torque_nm(_expected_permille(cmd, 298 * DT, lim, rated), rated), abs=1e-3)


def test_DRV_001_torque_clamped_before_encoding(make_rig):
    """10x the limit (both signs, with dither) never puts a torque above the limit on the wire."""
    limit = 0.1234
    r = make_rig(torque_limit_nm=limit)
    assert r.drive._load(C.MAX_TORQUE) == 246           # floor(0.1234 / 0.5 * 1000)
    for sign in (1.0, -1.0):
        r.wheel.write_command(WheelCommand(0.0, sign * 10 * limit, 1, dither_enabled=True,
                                           dither_amplitude_nm=0.05, dither_freq_rad_s=30.0))
        r.run(20)
    r.wheel.write_command(WheelCommand(0.0, 0.1, 2))
    r.run(2)
    wire = r.rpdos()
    assert len(wire) == 42
    assert all(abs(pm) * 0.5 / 1000.0 <= limit for _cw, pm in wire)
    assert max(pm for _cw, pm in wire) == 246 and min(pm for _cw, pm in wire) == -246
    assert wire[-1][1] == 200                           # an in-range command passes unchanged
    assert r.wheel.counters["clamped"] == 40
    assert abs(r.drive.applied_torque_nm) <= limit


def test_DRV_002_disable_and_non_finite_give_zero(make_rig):
    r = make_rig()
    r.wheel.write_command(WheelCommand(0.0, 0.2, 1, enable=False, dither_enabled=True,
                                       dither_amplitude_nm=0.01, dither_freq_rad_s=5.0))
    r.run(5)
    r.wheel.write_command(WheelCommand(0.0, math.nan, 2))
    r.run(5)
    assert all(pm == 0 for _cw, pm in r.rpdos())
    assert r.wheel.counters["rejected"] == 5
    assert r.drive.applied_torque_nm == 0.0
    assert r.wheel.fault is None


def _settle(r: Rig, timeout_s: float = 1.0) -> None:
    """Wait until the drive has processed every SYNC sent (lockstep stops waiting on a silent drive)."""
    end = time.monotonic() + timeout_s
    while r.drive.counters["sync_rx"] < r.wheel.counters["sync_tx"] and time.monotonic() < end:
        time.sleep(0.001)


def _assert_zero_torque_after_fault(r: Rig, n_after: int = 5) -> None:
    r.run(n_after)
    _settle(r)
    wire = r.rpdos()
    # from the first cycle after the fault: zero torque; from the second on: SHUTDOWN
    k = next(i for i, (cw, pm) in enumerate(wire) if cw == C.CW_SHUTDOWN) - 1
    assert wire[k] == (C.CW_ENABLE_OPERATION, 0)
    assert all(pm == 0 for _cw, pm in wire[k:])
    assert all(cw == C.CW_SHUTDOWN for cw, _pm in wire[k + 1:])
    assert r.drive.applied_torque_nm == 0.0
    assert r.drive.state != C.State.OPERATION_ENABLED


def _spin(r: Rig, n: int = 10) -> None:
    r.wheel.write_command(WheelCommand(0.0, 0.1, 1))
    r.run(n)
    assert r.wheel.fault is None and r.drive.applied_torque_nm == pytest.approx(0.1)


def test_DRV_003_heartbeat_lost(make_rig):
    r = make_rig()
    _spin(r)
    r.drive.stop_heartbeat()
    n = r.run(100, until=lambda: r.wheel.fault is not None)
    # last heartbeat at most one period before; detected when older than the timeout
    p = r.params
    assert n <= math.ceil((p.heartbeat_timeout_s + p.heartbeat_period_s) * HZ) + 1
    assert r.wheel.fault == "heartbeat_lost"
    assert r.wheel.counters["heartbeat_lost"] == 1
    _assert_zero_torque_after_fault(r)


def test_DRV_003_emcy(make_rig):
    r = make_rig()
    _spin(r)
    r.drive.emit_emcy(0x2310)
    n = r.run(10, until=lambda: r.wheel.fault is not None)
    assert n <= 1
    assert r.wheel.fault == "emcy:0x2310"
    assert r.wheel.counters["emcy"] == 1
    _assert_zero_torque_after_fault(r)


def test_DRV_003_tpdo_stop(make_rig):
    r = make_rig()
    _spin(r)
    r.drive.stop_tpdo()
    n = r.run(50, until=lambda: r.wheel.fault is not None)
    assert n <= math.ceil(r.params.tpdo_timeout_s * HZ) + 2
    assert r.wheel.fault == "tpdo_timeout"
    assert r.wheel.counters["tpdo_timeouts"] == 1
    assert r.wheel.read_tach().status == SampleStatus.TIMEOUT
    _assert_zero_torque_after_fault(r)


def test_DRV_003_drive_fault_state(make_rig):
    r = make_rig()
    _spin(r)
    r.drive.enter_fault(0x7121, emcy=False)
    n = r.run(10, until=lambda: r.wheel.fault is not None)
    assert n <= 1
    assert r.wheel.fault == "drive_fault"
    assert r.wheel.read_tach().status == SampleStatus.ERROR
    assert r.wheel.counters["emcy"] == 0
    _assert_zero_torque_after_fault(r)


def test_DRV_004_malformed_frames_counted_then_fault(make_rig):
    r = make_rig()
    _spin(r)
    r.drive.send_malformed(1, "tpdo_dlc")
    r.drive.send_malformed(1, "emcy_dlc")
    r.drive.send_malformed(1, "heartbeat_dlc")
    r.run(2)
    assert r.wheel.counters["malformed"] == 3
    assert r.wheel.fault is None                        # single bad frames: counted only
    r.drive.send_malformed(5)
    n = r.run(10, until=lambda: r.wheel.fault is not None)
    assert n <= 1
    assert r.wheel.fault == "malformed_frames"
    assert r.wheel.counters["malformed"] == 8
    _assert_zero_torque_after_fault(r)


def test_DRV_004_unexpected_cob_ids_counted_then_fault(make_rig):
    r = make_rig()
    _spin(r)
    for cob in (0x123, 0x186, 0x7FF):
        r.inject.send(can.Message(arbitration_id=cob, data=b"\x01\x02", is_extended_id=False))
    r.inject.send(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True))
    r.run(2)
    assert r.wheel.counters["unexpected"] == 4
    assert r.wheel.fault is None and r.drive.applied_torque_nm == pytest.approx(0.1)
    for i in range(60):                                  # a flood: 60 frames within one cycle
        r.inject.send(can.Message(arbitration_id=0x300 + (i % 16), data=b"", is_extended_id=False))
    n = r.run(10, until=lambda: r.wheel.fault is not None)
    assert n <= 1
    assert r.wheel.fault == "unexpected_frames"
    _assert_zero_torque_after_fault(r)


def test_DRV_005_orderly_stop(make_rig):
    r = make_rig()
    _spin(r)
    r.wheel.stop()
    r.wheel.stop()                                       # idempotent
    time.sleep(0.05)
    wire = r.rpdos()
    assert wire[-2:] == [(C.CW_ENABLE_OPERATION, 0), (C.CW_DISABLE_OPERATION, 0)]
    nmt = [bytes(m.data) for m in r.frames if m.arbitration_id == 0]
    assert nmt[-1] == bytes([0x80, NODE])
    assert r.drive.state != C.State.OPERATION_ENABLED
    assert r.drive.nmt_state == C.NMT_PRE_OPERATIONAL
    assert r.drive.applied_torque_nm == 0.0
    with pytest.raises(DriverError):
        r.wheel.cycle_once(1.0)


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_raw_can_log_written_and_readable(make_rig, tmp_path, suffix):
    path = tmp_path / f"bus{suffix}"
    r = make_rig(can_log_path=str(path))
    _spin(r, 20)
    counters = dict(r.wheel.counters)
    r.wheel.stop()
    msgs = list(can.LogReader(str(path)))
    ids = [m.arbitration_id for m in msgs]
    assert counters["tpdo_rx"] == 20
    # the two SYNCs of the orderly stop are answered too (before the stop's SDO reply)
    assert ids.count(C.COB_TPDO1 + NODE) == counters["tpdo_rx"] + 2
    assert ids.count(C.COB_SYNC) == counters["sync_tx"] + 2      # + the two of the orderly stop
    assert ids.count(C.COB_RPDO1 + NODE) == counters["rpdo_tx"] + 2
    assert ids.count(C.COB_SDO_RX + NODE) >= 10 and ids.count(C.COB_SDO_TX + NODE) >= 10
    rx = [m for m in msgs if m.arbitration_id == C.COB_TPDO1 + NODE]
    assert all(len(m.data) == 8 for m in rx)


def test_threaded_cycle_holds_rate(make_rig):
    # Timeouts widened: this checks the cycle, not the supervision, on a possibly loaded host.
    r = make_rig(threaded=True, tpdo_timeout_s=0.5, heartbeat_timeout_s=1.0)
    r.wheel.write_command(WheelCommand(0.0, 0.05, 1))
    time.sleep(0.6)
    c = dict(r.wheel.counters)
    r.wheel.stop()
    # 60 deadlines in 0.6 s; a cycle that overran skips whole periods (counted), never bursts
    assert 30 <= c["cycles"] <= 62
    assert c["cycles"] + c["overruns"] >= 55
    assert c["tpdo_rx"] >= c["cycles"] - 3
    assert r.wheel.fault is None
    assert r.drive.wheel.rate_rad_s > 0.1


def test_config_errors_name_the_field():
    for over, field in (({"cycle_hz": 300.0}, "can.cycle_hz"), ({"mode": "csv"}, "can.mode"),
                        ({"master_node_id": 5, "node_id": 5}, "can.master_node_id"),
                        ({"heartbeat_timeout_s": 0.05}, "can.heartbeat_timeout_s"),
                        ({"tpdo_timeout_s": 0.01}, "can.tpdo_timeout_s"),
                        ({"can_log_path": "x.txt"}, "can.can_log_path"),
                        ({"node_id": 0}, "can.node_id")):
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            can_params(over)
    assert isinstance(can_params(), CanBusParams)


def test_drive_leaving_operation_enabled_between_syncs_is_a_latched_fault():
    """A drive that drops to SWITCHED ON between two SYNCs is re-enabled by the next cyclic controlword
    before its TPDO (the statusword never shows it); the zero torque actual under a nonzero demand
    does: counted as ``reenabled_unseen`` and latched as the fault ``drive_disabled_unseen`` (zero
    torque, then disable; the flight code goes SAFE), never in a clean run."""
    from rwdither.fsw.interfaces import Mode
    from rwdither.harness import bench
    flight = config.load()
    r = bench.EmulatedRig(flight, "can", sensor=False)
    r.start()
    try:
        loop = bench.BenchPhase(r, bench._phase_config(flight, "offset"))
        loop.run(1.0, lambda t, w: 0.05)
        assert r.backend.counters["reenabled_unseen"] == 0 and r.backend.fault is None
        dropped = []

        def request(t, w):
            if not dropped:                       # between this tick's SYNC and the next
                r.drive.drop_to_switched_on()
                dropped.append(t)
            return 0.05
        n0 = len(loop.records)
        loop.run(1.0, request)
        assert dropped
        assert r.backend.counters["reenabled_unseen"] == 1
        assert r.backend.fault == "drive_disabled_unseen"
        assert loop.records[n0 + 1]["mode"] == int(Mode.SAFE)            # the next control cycle
        assert r.drive.state != C.State.OPERATION_ENABLED                  # disabled, not re-enabled
        assert r.drive.applied_torque_nm == 0.0
    finally:
        r.close()


@pytest.mark.parametrize("kind", ["immediate", "scheduled"])
def test_drop_to_switched_on_is_seen_by_the_driver_not_re_enabled_silently(make_rig, kind):
    """The fault injection ``drop_to_switched_on``, at once or scheduled at a drive time (it then
    acts right after that SYNC's TPDO): the driver latches ``drive_disabled_unseen`` at the next
    SYNC and sends zero torque, then SHUTDOWN; the torque never comes back."""
    r = make_rig()
    r.wheel.write_command(WheelCommand(0.0, 0.1, 1))
    r.run(20)
    assert r.wheel.fault is None and r.drive.applied_torque_nm > 0.0
    if kind == "immediate":
        r.drive.drop_to_switched_on()
    else:
        r.drive.schedule(r.drive.drive_t_s + 0.015, "drop_to_switched_on")
    r.run(6)
    assert r.wheel.fault == "drive_disabled_unseen"
    assert r.wheel.counters["reenabled_unseen"] == 1
    r.run(5)
    assert r.drive.applied_torque_nm == 0.0 and r.drive.state != C.State.OPERATION_ENABLED
    assert r.rpdos()[-1] == (C.CW_SHUTDOWN, 0)


def test_speed_limit_taking_the_torque_is_not_a_drop(make_rig):
    """At the wheel's speed limit the motor gives 0 torque under a demand: the drive shows it as an
    internal limit (statusword bit 11), and the driver counts it without a fault."""
    r = make_rig(start=False)
    r.drive.wheel = WheelModel(CFG.wheel, CFG.wheel.max_speed_rad_s * 1.01, 1e-3)
    r.wheel.start()
    r.wheel.write_command(WheelCommand(0.0, 0.1, 1))
    limited = []
    for _ in range(30):
        r.run(1)
        limited.append(bool(r.wheel._sample[1] & C.SW_INTERNAL_LIMIT))
    assert r.wheel.counters["reenabled_unseen"] >= 1        # 0 torque actual under a demand was seen
    assert any(limited)
    assert r.wheel.fault is None
