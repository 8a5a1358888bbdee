"""tools/emulate: the SLCAN (LAWICEL) adapter on a pty, bridged to a python-can virtual bus;
python-can's own ``slcan`` interface on the slave path; the CAN wheel over it; the emulator
as its own process."""
from __future__ import annotations

import os
import signal
import time
import uuid

import can
import canopen
import pytest
import yaml
from emulator_proc import start_emulator
from rwdither.drivers import cia402 as C
from rwdither.drivers.canopen_wheel import CanBusParams, CanopenWheel, can_params
from rwdither.fsw import config
from rwdither.fsw.clock import MonotonicClock
from rwdither.fsw.config import build_table
from rwdither.fsw.interfaces import WheelCommand
from rwdither.sim.cia402_drive import SimCia402Drive
from rwdither.tools.emulate import SlcanBridge, bench_config

canopen.Network.NOTIFIER_CYCLE = 0.01
CFG = config.load()


@pytest.fixture
def bridge():
    ch = f"sl-{uuid.uuid4().hex[:10]}"
    vb = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    br, path = SlcanBridge.open_pty(vb)
    br.start()
    try:
        yield br, path, peer, ch
    finally:
        br.stop()
        vb.shutdown()
        peer.shutdown()


def test_lawicel_commands(bridge):
    br = bridge[0]
    assert br.handle("C") == b"\r"
    assert br.handle("S6") == b"\r" and br.bitrate == 500_000
    assert br.handle("S4") == b"\r" and br.bitrate == 125_000
    assert br.handle("S") == b"\a" and br.handle("SX") == b"\a"
    assert br.handle("s031C") == b"\r"
    assert br.handle("t1230") == b"\a"                    # closed: no transmit
    assert br.handle("O") == b"\r" and br.is_open
    assert br.handle("S6") == b"\a"                       # bit rate only while closed
    assert br.handle("V") == b"V1013\r"
    assert br.handle("v").startswith(b"v") and br.handle("N") == b"NRWD1\r"
    assert br.handle("F") == b"F00\r"
    assert br.handle("Z1") == b"\r" and br.handle("Z2") == b"\a"
    assert br.handle("M00000000") == b"\r" and br.handle("mFFFFFFFF") == b"\r"
    assert br.handle("") == b"\r"
    assert br.handle("Q") == b"\a"
    # malformed frames are refused, never raise
    for bad in ("t12", "t1239", "t123201", "t12G100", "T1234567", "T2000000010", "r1230FF", "t8001AA"):
        assert br.handle(bad) == b"\a", bad
    assert br.handle("t1232ABCD") == b"z\r"
    assert br.handle("T1ABCDEF01FF") == b"Z\r"
    assert br.handle("r1232") == b"z\r"
    assert br.counters["frames_to_bus"] == 3


def test_encode_frames(bridge):
    br = bridge[0]
    assert br.encode(can.Message(arbitration_id=0x185, data=bytes.fromhex("3700e8030000f401"),
                                 is_extended_id=False)) == b"t18583700E8030000F401\r"
    assert br.encode(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)) == b"t0800\r"
    assert br.encode(can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True)) == b"T001ABCDE101\r"
    assert br.encode(can.Message(arbitration_id=0x700, is_remote_frame=True, dlc=1,
                                 is_extended_id=False)) == b"r7001\r"


def test_python_can_slcan_exchanges_frames_with_virtual_side(bridge):
    br, path, peer, _ch = bridge
    sb = can.Bus(interface="slcan", channel=path, sleep_after_open=0, bitrate=500_000)
    try:
        assert sb.get_version(1.0) == (10, 13)      # answered after C, S6, O: they are done
        assert br.is_open and br.bitrate == 500_000
        sent = [can.Message(arbitration_id=0x200 + i, data=bytes([i] * (i % 9)), is_extended_id=False)
                for i in range(20)]
        sent.append(can.Message(arbitration_id=0x18FF00F5, data=b"\xde\xad", is_extended_id=True))
        for m in sent:
            sb.send(m)
        got = [peer.recv(1.0) for _ in sent]
        assert [(g.arbitration_id, g.is_extended_id, bytes(g.data)) for g in got] == \
               [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent]
        back = [can.Message(arbitration_id=0x180 + i, data=bytes(range(i % 9)), is_extended_id=False)
                for i in range(20)]
        for m in back:
            peer.send(m)
        rx = []
        end = time.monotonic() + 2.0
        while len(rx) < len(back) and time.monotonic() < end:
            m = sb.recv(0.1)
            if m is not None:
                rx.append(m)
        assert [(m.arbitration_id, bytes(m.data)) for m in rx] == [(m.arbitration_id, bytes(m.data)) for m in back]
    finally:
        sb.shutdown()
    time.sleep(0.05)
    assert not br.is_open                                   # python-can closes the channel


def test_can_wheel_over_slcan_to_sim_drive(bridge):
    """The whole bench path in one process: CanopenWheel -> slcan -> pty -> bridge -> drive."""
    br, path, _peer, ch = bridge
    dbus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    drive = SimCia402Drive(dbus, 5, CFG.wheel, heartbeat_clock="wall")
    drive.start()
    sb = can.Bus(interface="slcan", channel=path, sleep_after_open=0, bitrate=500_000)
    # Timeouts widened: the path crosses a pty and three threads; this test is about the path.
    params = can_params({"interface": "slcan", "channel": path, "tpdo_timeout_s": 0.5,
                         "heartbeat_timeout_s": 1.0})
    w = CanopenWheel(params, CFG.tach_format(), MonotonicClock(), threaded=True, bus=sb)
    try:
        w.start()
        assert drive.state == C.State.OPERATION_ENABLED
        w.write_command(WheelCommand(0.0, 0.1, 1))
        time.sleep(0.5)
        c = dict(w.counters)
        assert w.fault is None, w.fault_history
        assert c["tpdo_rx"] >= 25 and c["cycles"] >= 25
        assert drive.wheel.rate_rad_s > 0.2
    finally:
        w.stop()
        sb.shutdown()
        drive.stop()
        dbus.shutdown()


def test_emulator_process_and_written_config(tmp_path):
    """``rwdither emulate`` as its own process; a bench master connects with the written config."""
    cfg_path = tmp_path / "bench.yaml"
    proc, lines = start_emulator(cfg_path, duration_s=30)
    try:
        doc = yaml.safe_load(cfg_path.read_text())
        assert doc["bench"]["wheel_bus"] == "can"
        params = build_table(CanBusParams, doc["can"], "can")
        assert params.interface == "slcan" and params.channel.startswith("/dev/")
        # widened for a loaded test host; the written values are validated above
        params = build_table(CanBusParams, {**doc["can"], "tpdo_timeout_s": 0.5,
                                            "heartbeat_timeout_s": 1.0}, "can")
        if "torque_sensor" in doc:
            assert doc["torque_sensor"]["baudrate"] == 115200 and os.path.exists(doc["torque_sensor"]["port"])
        sb = can.Bus(interface="slcan", channel=params.channel, sleep_after_open=0, bitrate=params.bitrate)
        w = CanopenWheel(params, CFG.tach_format(), MonotonicClock(), threaded=True, bus=sb)
        try:
            w.start()
            w.write_command(WheelCommand(0.0, 0.1, 1))
            time.sleep(0.5)
            assert w.fault is None, w.fault_history
            assert w.counters["tpdo_rx"] >= 25
            assert w.read_tach().counts >= 1            # it spins: > 1 LSB after 0.5 s at 0.1 N-m
        finally:
            w.stop()
            sb.shutdown()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "drive:" in out


def test_bench_config_shapes():
    can_sec = can_params({"interface": "slcan", "channel": "/dev/pts/9"}).__dict__
    d = bench_config("can", "/dev/pts/9", "/dev/pts/10", dict(can_sec))
    assert d["bench"] == {"wheel_bus": "can"} and d["can"]["channel"] == "/dev/pts/9"
    assert d["torque_sensor"] == {"port": "/dev/pts/10", "baudrate": 115200}
    s = bench_config("serial", "/dev/pts/3", None, {}, profile="rwdither-nsp")
    assert s == {"bench": {"wheel_bus": "serial"},
                 "serial_wheel": {"port": "/dev/pts/3", "baudrate": 115200, "profile": "rwdither-nsp"}}
    # the default serial profile (rw4-12) polls three exchanges: 40 Hz at 115200 (docs/wheels.md)
    s = bench_config("serial", "/dev/pts/3", None, {})
    assert s["serial_wheel"] == {"port": "/dev/pts/3", "baudrate": 115200, "poll_hz": 40.0, "reply_timeout_s": 0.0073}
    s = bench_config("serial", "/dev/pts/3", None, {}, torque_limit_nm=0.5)
    from rwdither.drivers.nsp_wheel import SerialWheelParams
    assert SerialWheelParams.from_mapping(s["serial_wheel"]).torque_limit_nm == 0.5
