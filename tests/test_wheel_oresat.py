"""The ``oresat`` wheel profile: the OreSat reaction wheel over CANopen (drivers/oresat_wheel.py,
sim/oresat_node.py; docs/wheels.md ``oresat``). ORS-001..009.

Golden frames are transcribed from the wheel's public sources (tests/data/SOURCES.md, "OreSat
reaction wheel"); the wheel's EDS is generated at test time by its maker's tool (oresat-configs),
never committed.
"""
from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import canopen
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.drivers import oresat_wheel as W
from rwdither.drivers.base import DriverError
from rwdither.drivers.cia402 import EdsError, load_eds
from rwdither.fsw import config as cfgmod
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import SampleStatus, TachFormat, WheelCommand
from rwdither.harness.bench import EmulatedRig
from rwdither.sim.oresat_node import SimOresatWheel
from rwdither.tools import cli

from tests.emulator_proc import REPO, start_emulator, without_torque_sensor

FLIGHT = cfgmod.load()


@pytest.fixture(scope="module")
def eds(tmp_path_factory) -> Path:
    """The wheel's EDS as its maker's tool writes it (``oresat-configs eds rw_1``), unmodified."""
    d = tmp_path_factory.mktemp("oresat_eds")
    subprocess.run([sys.executable, "-m", "oresat_configs", "eds", "rw_1", "-d", str(d)], check=True,
                   capture_output=True, timeout=120, cwd=d)
    (path,) = d.glob("*.eds")
    return path


def _rig(**kw) -> EmulatedRig:
    rig = EmulatedRig(FLIGHT, "can", sensor=False, wheel_profile="oresat", **kw)
    rig.start()
    return rig


def _run(rig: EmulatedRig, t0: float, t1: float, torque_nm: float = 0.0) -> float:
    """Tick the rig from ``t0`` to ``t1`` holding ``torque_nm``; -> the time reached."""
    rig.backend.write_command(WheelCommand(t0, torque_nm, True))
    k = 0
    t = t0
    while t < t1 - 1e-9:
        t = t0 + k / rig.drive_hz
        rig.tick(t)
        k += 1
    return t


# ------------------------------------------------------------------------------------------------
# golden frames from the public sources
# ------------------------------------------------------------------------------------------------
def test_ORS_001_golden_frames_from_the_wheel_interface_doc():
    """Frames transcribed from oresat-reaction-wheel-firmware docs/can-interface.md ("TPDOs" and
    "Typical command sequences"): TPDO2 0x2BC of wheel 1 at 50 rev/s, TPDO1 in torque control with
    no errors, the expedited SDO downloads 0x4004:01 = 16 and 0x4005:01 = 50.0 (f32)."""
    # TPDO2: motor_vel f32 50.0 = 0x42480000, motor_current f32 1.5 = 0x3FC00000, little-endian
    assert W.decode_tpdo2(bytes.fromhex("00004842 0000C03F")) == (50.0, 1.5)
    # TPDO1: current_state 4 (TORQUE_CONTROL), procedure_result 1, errors 0 (6 bytes)
    assert W.decode_tpdo1(bytes.fromhex("0401 00000000")) == (4, 1, 0)
    # errors bit 8 motor_overcurrent and bit 6 vbus_undervoltage (oresat-configs reaction_wheel.yaml)
    assert W.error_names(W.decode_tpdo1(bytes.fromhex("0300 40010000"))[2]) == "vbus_undervoltage+motor_overcurrent"
    # SDO download (CiA 301 expedited): 0x2F one byte, 0x23 four bytes; index LE, sub, data
    assert bytes([0x2F, 0x04, 0x40, 0x01, 16, 0, 0, 0]) == bytes.fromhex("2F04400110000000")
    assert bytes([0x23, 0x05, 0x40, 0x01]) + W.encode_setpoint(50.0) == bytes.fromhex("2305400100004842")
    # COB-IDs of the four wheels (node ids 0x3C, 0x40, 0x44, 0x48): TPDO1 0x1BC .. 0x1C8, TPDO2 0x2BC ..
    assert [W.COB_TPDO[0] + n for n in W.NODE_IDS] == [0x1BC, 0x1C0, 0x1C4, 0x1C8]
    assert [W.COB_TPDO[1] + n for n in W.NODE_IDS] == [0x2BC, 0x2C0, 0x2C4, 0x2C8]
    with pytest.raises(ValueError, match="6 bytes"):
        W.decode_tpdo1(bytes(8))


def test_ORS_001_the_driver_and_emulator_put_the_documented_frames_on_the_bus(tmp_path):
    """The raw CAN log of a lockstep run holds the sequence of the doc: NMT start 01 3C, 0x63C
    2F 04 40 01 04 (torque control), setpoints 23 05 40 01 <f32>, TPDO1 0x1BC (6 bytes), TPDO2 0x2BC
    (8 bytes), heartbeat 0x73C 05."""
    log_path = tmp_path / "oresat.asc"
    rig = _rig(can_log_path=str(log_path))
    try:
        _run(rig, 0.0, 1.2, 0.01)
    finally:
        rig.close()
    frames = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log_path))]
    assert (0x000, bytes([0x01, 0x3C])) in frames
    assert (0x63C, bytes.fromhex("2F04400104000000")) in frames
    assert (0x63C, bytes.fromhex("23054001") + W.encode_setpoint(0.01)) in frames
    assert {len(d) for c, d in frames if c == 0x1BC} == {6} and {len(d) for c, d in frames if c == 0x2BC} == {8}
    assert (0x73C, b"\x05") in frames
    i_state = frames.index((0x63C, bytes.fromhex("2F04400104000000")))
    i_set = frames.index((0x63C, bytes.fromhex("23054001") + W.encode_setpoint(0.01)))
    assert i_state < i_set                     # the state first, then the setpoint (can-interface.md)


# ------------------------------------------------------------------------------------------------
# the maker's EDS, unmodified
# ------------------------------------------------------------------------------------------------
def test_ORS_002_the_makers_eds_loads_and_boots_unmodified(eds):
    od = W.load_oresat_eds(eds, 0x3C)
    assert od[0x1801][1].default == 0x2BC and od[0x4001][1].data_type == 0x08
    with pytest.raises(EdsError, match="0x6502"):
        load_eds(eds, 0x3C)                     # not a CiA 402 drive's EDS
    rig = _rig(eds_path=str(eds))
    try:
        _run(rig, 0.0, 1.0, 0.02)
        assert rig.backend.fault is None and rig.backend.wheel_state == W.STATE_TORQUE_CONTROL
        assert rig.truth.rate_rad_s > 0.0
        assert abs(rig.backend.drive_rate_rad_s - rig.truth.rate_rad_s) < 0.05
    finally:
        rig.close()


def test_ORS_002_a_cia402_eds_is_refused_as_the_wheels(tmp_path):
    from rwdither.drivers.cia402 import default_eds_path
    with pytest.raises(EdsError, match=r"lacks 0x4000:01 .*not the OreSat reaction wheel's EDS \(a CiA 402"):
        W.load_oresat_eds(default_eds_path(), 0x3C)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_ORS_002_a_mutated_eds_loads_or_is_refused_in_one_line(eds, tmp_path, data):
    lines = eds.read_text().splitlines()
    i = data.draw(st.integers(0, len(lines) - 1))
    new = data.draw(st.sampled_from(["", "DataType=0x0008", "DefaultValue=zz", "[4001sub1]", "AccessType=wo",
                                     "DefaultValue=0x40010121", "ParameterName"]))
    p = tmp_path / "m.eds"
    p.write_text("\n".join(lines[:i] + [new] + lines[i + 1:]))
    try:
        W.load_oresat_eds(p, 0x3C)
    except EdsError as e:
        assert "\n" not in str(e) and str(p) in str(e)


# ------------------------------------------------------------------------------------------------
# a client that is not our driver
# ------------------------------------------------------------------------------------------------
def test_ORS_003_a_canopen_remote_node_drives_the_emulated_wheel(eds):
    """canopen's RemoteNode on the maker's EDS, on a python-can virtual bus: reads the state over SDO,
    starts the node, requests torque control, writes a torque, and reads the speed from TPDO2."""
    ch = f"ors-{uuid.uuid4().hex[:8]}"
    wheel_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    wheel = SimOresatWheel(wheel_bus, 0x3C, FLIGHT.wheel, W.load_oresat_eds(eds, 0x3C))
    wheel.start()
    net = canopen.Network()
    net.connect(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        node = net.add_node(0x3C, str(eds))
        assert node.sdo["ctrl_stat"]["current_state"].raw == W.STATE_IDLE
        node.tpdo.read(from_od=True)
        net.nmt.send_command(0x01)
        node.sdo["requested"]["state"].raw = W.STATE_TORQUE_CONTROL
        assert node.sdo["ctrl_stat"]["current_state"].raw == W.STATE_TORQUE_CONTROL
        node.sdo["signals"]["setpoint"].raw = 0.05
        for k in range(1, 102):               # TPDOs every 100 ms from the burst at 0.01 s: the last at 1.01 s
            wheel.advance_to(k * 0.01)
        assert wheel.wheel.rate_rad_s > 0.5                    # 0.05 N-m for 1 s spun it up
        end = time.monotonic() + 10.0          # the client's notifier thread decodes the last TPDO2
        while not math.isclose(node.tpdo[2]["motor.velocity"].phys, wheel.velocity_rev_s, rel_tol=1e-6) \
                and time.monotonic() < end:
            time.sleep(0.01)
        assert math.isclose(node.tpdo[2]["motor.velocity"].phys, wheel.velocity_rev_s, rel_tol=1e-6)
        assert node.tpdo[1]["ctrl_stat.errors"].raw == 0
    finally:
        net.disconnect()
        wheel.stop()
        wheel_bus.shutdown()


# ------------------------------------------------------------------------------------------------
# wrong dialects
# ------------------------------------------------------------------------------------------------
def test_ORS_004_the_oresat_driver_refuses_a_cia402_drive_in_one_line():
    from rwdither.sim.cia402_drive import SimCia402Drive
    ch = f"ors-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    drive = SimCia402Drive(bus, 0x3C, FLIGHT.wheel)
    drive.start()
    try:
        wheel = W.OresatWheel(W.oresat_params({"channel": ch}), TachFormat(), SimClock(0.0), threaded=False)
        with pytest.raises(DriverError) as e:
            wheel.start()
        msg = str(e.value)
        assert "\n" not in msg and "not an OreSat reaction wheel" in msg and "CiA 402 drive" in msg, msg
        assert not wheel.running
    finally:
        drive.stop()
        bus.shutdown()


def test_ORS_004_bench_with_can_profile_oresat_against_a_cia402_drive_exits_3(tmp_path, capsys):
    from rwdither.sim.cia402_drive import SimCia402Drive
    ch = f"ors-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    drive = SimCia402Drive(bus, 0x3C, FLIGHT.wheel, heartbeat_clock="wall")
    drive.start()
    cfg = tmp_path / "b.yaml"
    cfg.write_text(yaml.safe_dump({"bench": {"wheel_bus": "can"},
                                   "can": {"interface": "virtual", "channel": ch, "profile": "oresat", "node_id": 60}}))
    try:
        rc = cli.main(["bench", str(cfg), "--experiment", "reversal", "--duration", "1", "--out", str(tmp_path)])
    finally:
        drive.stop()
        bus.shutdown()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3
    assert any("not an OreSat reaction wheel" in line and "CiA 402" in line for line in err), err


def test_ORS_004_the_cia402_driver_refuses_the_oresat_wheel():
    from rwdither.drivers.canopen_wheel import CanopenWheel, can_params
    ch = f"ors-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    wheel = SimOresatWheel(bus, 5, FLIGHT.wheel, W.object_dictionary(5))
    wheel.start()
    try:
        drv = CanopenWheel(can_params({"channel": ch}), TachFormat(), SimClock(0.0), threaded=False,
                           boot_timeout_s=0.5)
        with pytest.raises(DriverError):
            drv.start()
        assert wheel.applied_nm == 0.0 and wheel.state == W.STATE_IDLE       # never driven
    finally:
        wheel.stop()
        bus.shutdown()


# ------------------------------------------------------------------------------------------------
# the driver's cycle
# ------------------------------------------------------------------------------------------------
def test_ORS_005_setpoint_sent_when_it_changes_clamped_and_speed_held_between_tpdos():
    rig = _rig()
    be, node = rig.backend, rig.wheel_node
    try:
        t = _run(rig, 0.0, 0.5, 0.02)
        sdo = be.counters["sdo_tx"]
        t = _run(rig, t + 0.01, 1.0, 0.02)                     # the same torque: nothing more sent
        assert be.counters["sdo_tx"] == sdo and be.counters["setpoints_unchanged"] > 0
        assert node.applied_nm == pytest.approx(0.02)
        t = _run(rig, t + 0.01, 1.1, 10.0)                     # 10 N-m: clamped to the limit
        assert be.counters["clamped"] > 0 and node.applied_nm == pytest.approx(be.params.torque_limit_nm)
        _run(rig, t + 0.01, 1.2, math.nan)                     # non-finite: zero, counted
        assert be.counters["rejected"] > 0 and node.applied_nm == 0.0
        # the tach: TPDO2 every 100 ms, held between (same seq, stamped when it arrived)
        seqs, stamps = [], []
        for k in range(1, 31):
            rig.tick(1.2 + k * 0.01)
            s = be.read_tach()
            seqs.append(s.seq)
            stamps.append(s.t_s)
            assert s.status == SampleStatus.OK
        # a new sample at 1.3, 1.4 and 1.5 s (ticks 10, 20, 30), the one of 1.2 s held before
        assert [seqs.count(q) for q in sorted(set(seqs))] == [9, 10, 10, 1] and len(set(stamps)) == 4
        counts, sign = rig.backend.tach_format.encode(be.drive_rate_rad_s)
        assert (s.counts, s.sign) == (counts, sign)
        assert be.fault is None
    finally:
        rig.close()
    assert node.state == W.STATE_IDLE and node.applied_nm == 0.0     # stop: setpoint 0, then idle


def test_ORS_005_an_edge_triggered_wheel_gets_its_first_setpoint():
    """The wheel acts on a setpoint only when it differs from the last it saw: a wheel left at a setpoint
    of 0.03 by an earlier session still applies the driver's 0 at boot, and then 0.03 again."""
    rig = EmulatedRig(FLIGHT, "can", sensor=False, wheel_profile="oresat")
    node = rig.wheel_node
    node._last_setpoint = 0.03
    rig.start()
    try:
        assert node.applied_nm == 0.0
        _run(rig, 0.0, 0.1, 0.03)
        assert node.applied_nm == pytest.approx(0.03)
    finally:
        rig.close()


# ------------------------------------------------------------------------------------------------
# faults
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("inject,fault", [
    (lambda n: n.set_errors(1 << 8), "wheel_error"),
    (lambda n: n.silent(), "silent"),
    (lambda n: n.stop_heartbeat(), "heartbeat_lost"),
    (lambda n: n.nack_setpoints(5), "sdo_failed"),
    (lambda n: n.send_malformed(6, "tpdo2_dlc"), "malformed_frames"),
    (lambda n: (n._reset_wheel_state(), n._boot()), "wheel_reset"),
])
def test_ORS_006_faults_latch_and_end_with_zero_torque_then_idle(inject, fault):
    rig = _rig()
    be, node = rig.backend, rig.wheel_node
    try:
        t = _run(rig, 0.0, 0.5, 0.02)
        assert be.fault is None and node.applied_nm > 0
        inject(node)
        # the setpoint must change for a NACK to be seen: a ramp
        for k in range(1, 400):
            be.write_command(WheelCommand(t, 0.02 + 1e-4 * k, True))
            rig.tick(t + k * 0.01)
            if be.fault is not None and k > 5:
                break
        assert be.fault == fault, (be.fault, be.fault_history)
        for j in range(1, 4):
            rig.tick(t + (k + j) * 0.01)
        if fault != "silent":                        # the wheel still answers SDOs: zero torque, then idle
            assert node.applied_nm == 0.0 and node.state in (W.STATE_IDLE, W.STATE_CONTROLLER_ERROR)
        if fault == "wheel_error":
            assert be.read_tach().status == SampleStatus.ERROR
    finally:
        rig.close()


def test_ORS_006_one_nack_is_counted_and_the_setpoint_sent_again():
    rig = _rig()
    be, node = rig.backend, rig.wheel_node
    try:
        t = _run(rig, 0.0, 0.2, 0.0)
        node.nack_setpoints(1)
        _run(rig, t + 0.01, 0.4, 0.015)
        assert be.fault is None and node.counters["nacked"] == 1 and be.counters["sdo_errors"] == 1
        assert node.applied_nm == pytest.approx(0.015)
    finally:
        rig.close()


# ------------------------------------------------------------------------------------------------
# parsers: any frame
# ------------------------------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=12))
def test_ORS_007_decoders_take_any_bytes(data):
    for fn in (W.decode_tpdo1, W.decode_tpdo2):
        try:
            out = fn(data)
        except ValueError:
            continue
        assert isinstance(out, tuple)


_COBS = [0x1BC, 0x2BC, 0x3BC, 0x4BC, 0x73C, 0xBC]


@pytest.fixture(scope="module")
def bare_driver():
    """A driver that has not booted, its receive path fed by hand (its COB-IDs are the defaults)."""
    d = W.OresatWheel(W.oresat_params({"channel": "unused"}), TachFormat(), SimClock(0.0), threaded=False,
                      malformed_limit=10 ** 9)
    d._cycling = True
    return d


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from(_COBS + [0x5BC, 0x123]), st.binary(max_size=8)), max_size=20))
def test_ORS_007_any_frames_never_raise_and_the_counters_add_up(bare_driver, frames):
    d = bare_driver
    kinds = ("tpdo1_rx", "tpdo2_rx", "tpdo_other_rx", "heartbeat_rx", "emcy", "malformed")
    before = {k: d.counters[k] for k in (*kinds, "node_frames_rx")}
    for cob, data in frames:
        d._on_frame(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        s = d.read_tach()
        assert s.status in tuple(SampleStatus) and 0 <= s.counts <= d.tach_format.max_counts
    mine = sum(1 for c, _ in frames if c in _COBS)
    assert d.counters["node_frames_rx"] - before["node_frames_rx"] == mine
    assert sum(d.counters[k] - before[k] for k in kinds) == mine


# ------------------------------------------------------------------------------------------------
# the bench: emulated lockstep, HIL replay, two processes
# ------------------------------------------------------------------------------------------------
def _bench(*args: str) -> tuple[int, dict]:
    r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", *args, "--json"],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    return r.returncode, (json.loads(r.stdout) if r.returncode in (0, 4) else {"stderr": r.stderr})


def test_ORS_008_emulated_reversal_and_a_short_hil_replaying_to_zero_differences(tmp_path):
    rc, m = _bench("--emulated", "can", "--wheel", "oresat", "--experiment", "reversal", "--duration", "2",
                   "--out", str(tmp_path / "rev"))
    assert rc == 0 and m["faults"] == 0, m
    for c in m["cases"].values():
        assert c["faults"] == 0 and c["max_rate_rad_s"] > 0.0 > c["min_rate_rad_s"], c
    log = tmp_path / "hil.log.csv"
    rc, m = _bench("--emulated", "can", "--wheel", "oresat", "--experiment", "zero-crossing", "--case",
                   "offset_dither", "--duration", "4", "--log", str(log), "--out", str(tmp_path / "hil"))
    assert rc == 0 and m["faults"] == 0 and m["peak_roll_error_arcsec"] > 0, m
    r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "replay", str(log)], capture_output=True,
                       text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_ORS_009_bench_reversal_against_the_emulator_process(tmp_path):
    """``rwdither emulate --wheel oresat --write-config`` and ``rwdither bench`` in two processes."""
    cfg = tmp_path / "b.yaml"
    proc, lines = start_emulator(cfg, "--wheel", "oresat")
    try:
        assert any(line.startswith("CAN wheel (oresat, SLCAN adapter, node 60): /dev/") for line in lines), lines
        doc = yaml.safe_load(cfg.read_text())
        assert doc["can"]["profile"] == "oresat" and doc["can"]["node_id"] == 0x3C
        without_torque_sensor(cfg)
        rc, m = _bench(str(cfg), "--experiment", "reversal", "--duration", "1", "--out", str(tmp_path / "out"))
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    assert rc == 0 and m["faults"] == 0, m
    assert m["cycles"] > 0 and all(c["faults"] == 0 for c in m["cases"].values()), m
    assert proc.returncode == 0, out
    assert "setpoints" in out.splitlines()[-1]                 # the emulator's counters at the end


def test_ORS_007_setpoint_encoding_round_trips_float32():
    for x in (0.0, -0.0, 1e-30, 0.0123, -0.5, 1e39):
        v = struct.unpack("<f", W.encode_setpoint(x))[0]
        assert v == W.f32(x)
    assert W.f32(1e39) == math.inf
