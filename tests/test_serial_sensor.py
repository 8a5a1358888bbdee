"""Serial torque sensor driver against the simulated device on a real pty (and a loopback socket).

Requirements exercised (spec: docs/torque_sensor.md):
  TSD-001 the parameter table is validated; a bad field stops start-up with its name
  TSD-002 samples are time-stamped on arrival with the injected clock and carry the device seq
  TSD-003 missed sequence numbers are counted as gaps, modulo 2**16
  TSD-004 corrupt frames are counted and dropped; garbage on the line is survived
  TSD-005 silence is detected within stale_after_s (lockstep) / stale_after_s + timeout_s (threaded)
  TSD-006 device status and non-finite values mark the sample ERROR
  TSD-007 serial errors never raise from read_torque/poll; they are counted and the port reopened
"""
from __future__ import annotations

import math
import socket
import threading
import time

import pytest
from rwdither.drivers.base import DriverError
from rwdither.drivers.serial_sensor import SerialTorqueSensor, TorqueSensorParams, load_params
from rwdither.fsw.clock import MonotonicClock, SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import SampleStatus, TorqueSensor
from rwdither.sim.torque_sensor_device import TorqueSensorDevice


class Source:
    """A settable true torque (N-m)."""

    def __init__(self, value: float = 0.0) -> None:
        self.value = value

    def __call__(self) -> float:
        return self.value


def wait_for(pred, timeout_s: float = 2.0, step=None) -> bool:
    """Poll ``pred`` (after ``step()``) until true; the pty delivers asynchronously (< 1 ms)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if step is not None:
            step()
        if pred():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)


@pytest.fixture
def rig():
    """Lockstep rig: device on a pty, driver (threaded=False) on a SimClock."""
    src = Source(0.0)
    dev, path = TorqueSensorDevice.open_pty(source=src, rate_hz=100.0, noise_nm=0.0, seed=1)
    clock = SimClock(0.0)
    drv = SerialTorqueSensor(load_params({"port": path, "stale_after_s": 0.1}), clock, threaded=False)
    drv.start()
    yield dev, drv, clock, src
    drv.stop()
    dev.close()


def emit(dev, drv, clock, n=1, dt_s=0.01):
    """Device emits n samples 10 ms apart; the driver polls until they are all accounted for."""
    for _ in range(n):
        clock.advance(dt_s)
        before = dev.counters["frames_sent"]
        dev.emit_once(clock.now_s())
        if dev.counters["frames_sent"] > before:
            target = drv.counters["frames"] + drv.counters["crc_errors"] + 1
            assert wait_for(lambda target=target: drv.counters["frames"] + drv.counters["crc_errors"] >= target,
                            step=drv.poll)


# ------------------------------------------------------------------------------- params

def test_TSD_001_params_defaults_and_field_errors():
    p = load_params({"port": "/dev/ttyUSB0"})
    assert p == TorqueSensorParams(port="/dev/ttyUSB0")
    assert (p.baudrate, p.scale, p.offset_nm) == (115200, 1.0, 0.0)
    with pytest.raises(ConfigError, match=r"torque_sensor\.baudrate"):
        load_params({"port": "x", "baudrate": 9})
    with pytest.raises(ConfigError, match=r"torque_sensor\.port: missing"):
        load_params({})
    with pytest.raises(ConfigError, match=r"torque_sensor\.port"):
        load_params({"port": "  "})
    with pytest.raises(ConfigError, match=r"torque_sensor\.stale_after_s"):
        load_params({"port": "x", "stale_after_s": 0})
    with pytest.raises(ConfigError, match=r"torque_sensor\.scale"):
        load_params({"port": "x", "scale": 0.0})
    with pytest.raises(ConfigError, match=r"torque_sensor\.rate_hz: unknown key"):
        load_params({"port": "x", "rate_hz": 5})


def test_TSD_007_open_failure_is_a_driver_error_with_cause():
    drv = SerialTorqueSensor(load_params({"port": "/dev/does-not-exist-torque"}), SimClock())
    with pytest.raises(DriverError) as ei:
        drv.start()
    assert ei.value.__cause__ is not None
    assert drv.counters["serial_errors"] == 1
    assert drv.read_torque() is None and drv.poll() == 0     # not started: quiet, no raise
    drv.stop()


# ------------------------------------------------------------------------------- lockstep on a pty

def test_TSD_002_samples_arrive_in_order_stamped_on_arrival(rig):
    dev, drv, clock, src = rig
    assert isinstance(drv, TorqueSensor)
    seen = []
    for i in range(20):
        src.value = 0.001 * i
        emit(dev, drv, clock)
        s = drv.read_torque()
        assert s is not None and s.status == SampleStatus.OK
        seen.append(s)
        assert drv.read_torque() is None               # nothing new since the last call
    assert [s.seq for s in seen] == list(range(20))
    assert all(b.t_s > a.t_s for a, b in zip(seen, seen[1:], strict=False))
    assert seen[-1].t_s == pytest.approx(clock.now_s())
    assert [s.torque_nm for s in seen] == pytest.approx([0.001 * i for i in range(20)], abs=1e-9)
    assert drv.last_device_sample.t_device_us == int(clock.now_s() * 1e6)
    c = drv.counters
    assert c["frames"] == 20 and c["gaps"] == 0 and c["crc_errors"] == 0 and c["garbage_bytes"] == 0


def test_TSD_002_read_torque_returns_newest_and_counts_overwritten(rig):
    dev, drv, clock, src = rig
    for i in range(5):
        src.value = 0.01 * i
        emit(dev, drv, clock)
    s = drv.read_torque()
    assert s.seq == 4 and s.torque_nm == pytest.approx(0.04, abs=1e-7)
    assert drv.counters["overwritten"] == 4
    assert drv.read_torque() is None


def test_TSD_002_scale_and_offset_applied():
    src = Source(2.0)
    with TorqueSensorDevice.open_pty(source=src)[0] as dev:
        clock = SimClock()
        drv = SerialTorqueSensor(load_params({"port": dev.slave_path, "scale": 0.05,
                                              "offset_nm": 0.01}), clock, threaded=False)
        drv.start()
        try:
            emit(dev, drv, clock)
            assert drv.read_torque().torque_nm == pytest.approx(0.05 * 2.0 - 0.01, rel=1e-6)
        finally:
            drv.stop()


def test_TSD_003_gaps_counted_when_device_skips(rig):
    dev, drv, clock, _ = rig
    emit(dev, drv, clock, 3)
    dev.skip_next(4)
    emit(dev, drv, clock, 6)          # 4 suppressed, 2 sent
    assert drv.counters["gaps"] == 4
    dev.go_silent()
    emit(dev, drv, clock, 3)
    dev.resume()
    emit(dev, drv, clock, 1)
    assert drv.counters["gaps"] == 4 + 3 == dev.counters["frames_suppressed"]
    assert drv.last_sample.seq == 12 and drv.counters["frames"] == 3 + 2 + 1


def test_TSD_003_gap_counting_wraps_and_handles_duplicates_and_restarts(rig):
    dev, drv, clock, _ = rig
    dev.seq = 65533
    emit(dev, drv, clock, 5)          # 65533, 65534, 65535, 0, 1
    assert drv.last_sample.seq == 1 and drv.counters["gaps"] == 0
    dev.seq = 65534                   # wraps with a gap: 65534 after 1 is a backward jump ...
    emit(dev, drv, clock)
    assert drv.counters["seq_resets"] == 1 and drv.counters["gaps"] == 0
    dev.seq = 3                       # ... then 3 after 65534: 4 numbers missed (65535, 0, 1, 2)
    emit(dev, drv, clock)
    assert drv.counters["gaps"] == 4
    dev.seq = 3                       # the same number again: a duplicate, not a new sample
    drv.read_torque()
    emit(dev, drv, clock)
    assert drv.counters["duplicates"] == 1 and drv.read_torque() is None


def test_TSD_004_crc_errors_counted_and_frame_dropped(rig):
    dev, drv, clock, _ = rig
    emit(dev, drv, clock, 2)
    dev.corrupt_next_crc()
    emit(dev, drv, clock, 3)
    c = drv.counters
    assert c["crc_errors"] == 1 and c["frames"] == 4
    assert c["gaps"] == 1                             # the corrupted sample's seq is missing
    assert drv.last_sample.seq == 4


def test_TSD_004_garbage_on_the_line_survived(rig):
    dev, drv, clock, _ = rig
    emit(dev, drv, clock, 2)
    junk = b""
    for _k in range(10):
        junk += dev.inject_garbage(200)
        emit(dev, drv, clock, 2)
    c = drv.counters
    # every frame after each burst arrives: zeros in the garbage resync, the tail of a
    # zero-free run is recovered, and no garbage is mistaken for a sample
    assert c["frames"] == 22 and c["gaps"] == 0
    assert drv.last_sample.seq == 21
    assert c["garbage_bytes"] == len(junk) - junk.count(0)       # every garbage byte, no more
    errors = c["cobs_errors"] + c["bad_length"] + c["crc_errors"] + c["bad_version"]
    assert errors + c["tail_recoveries"] >= 10                   # each burst was noticed


def test_TSD_005_silent_detected_exactly_after_stale_after_s_lockstep(rig):
    dev, drv, clock, _ = rig
    assert not drv.silent                             # just started: within stale_after_s
    emit(dev, drv, clock, 3)
    t_last = drv.last_sample.t_s
    dev.go_silent()
    clock.sleep_until(t_last + 0.099)                 # 1 ms short of stale_after_s: not silent
    drv.poll()
    assert not drv.silent and drv.counters["timeouts"] == 0
    clock.advance(0.002)                              # 1 ms past stale_after_s: silent
    drv.poll()
    assert drv.silent and drv.fault == "silent" and drv.counters["timeouts"] == 1
    clock.advance(1.0)
    drv.poll()
    assert drv.counters["timeouts"] == 1              # one outage, one timeout
    dev.resume()
    emit(dev, drv, clock)
    assert not drv.silent and drv.fault is None


def test_TSD_006_device_status_and_non_finite_values_mark_error():
    def broken():
        raise RuntimeError("bridge open")
    dev, path = TorqueSensorDevice.open_pty(source=Source(0.0))
    clock = SimClock()
    drv = SerialTorqueSensor(load_params({"port": path}), clock, threaded=False)
    drv.start()
    try:
        emit(dev, drv, clock)
        assert drv.read_torque().status == SampleStatus.OK
        dev.source = broken                          # -> status SENSOR_FAULT
        emit(dev, drv, clock)
        assert drv.read_torque().status == SampleStatus.ERROR
        assert drv.last_device_sample.status == 0x02 and drv.counters["status_errors"] == 1
        dev.source = Source(100.0)                   # beyond the device's 2 N-m full scale
        emit(dev, drv, clock)
        assert drv.read_torque().status == SampleStatus.ERROR
        assert drv.last_device_sample.torque_nm == 2.0 and drv.last_device_sample.status == 0x01
        dev.full_scale_nm = math.inf
        dev.source = Source(1e39)                    # beyond float32: +inf on the wire
        emit(dev, drv, clock)
        s = drv.read_torque()
        assert s.status == SampleStatus.ERROR and s.torque_nm == math.inf
        assert drv.counters["range_errors"] == 1 and drv.counters["status_errors"] == 2
        dev.source = Source(0.01)
        emit(dev, drv, clock)
        assert drv.read_torque().status == SampleStatus.OK
    finally:
        drv.stop()
        dev.close()


def test_TSD_007_port_vanishes_counted_never_raises_and_reopens(rig):
    dev, drv, clock, _ = rig
    emit(dev, drv, clock, 2)
    assert drv.read_torque().seq == 1
    dev.close()                                       # the pty disappears under the driver
    for _ in range(5):
        assert drv.poll() == 0
        assert drv.read_torque() is None
        clock.advance(0.2)
    c = drv.counters
    assert c["serial_errors"] >= 2                   # the read error plus failed reopens
    assert drv.fault is not None and drv.fault.startswith("serial")
    assert drv.silent
    # a new device: the driver reopens its port on the reopen interval of its clock
    dev2, path2 = TorqueSensorDevice.open_pty(source=Source(0.3))
    try:
        drv.params = load_params({"port": path2, "stale_after_s": 0.1})
        clock.advance(1.0)
        drv.poll()
        assert drv.counters["reopens"] == 1 and drv.fault == "silent"    # open, no frame yet
        emit(dev2, drv, clock, 2)
        assert drv.read_torque().torque_nm == pytest.approx(0.3, rel=1e-6)
        assert drv.fault is None and not drv.silent
        # seq tracking spans the reopen: the new device's seq 0 after 1 reads as a device restart
        assert drv.counters["seq_resets"] == 1 and drv.counters["gaps"] == 0
    finally:
        dev2.close()


# ------------------------------------------------------------------------------- threaded, real time

def test_TSD_002_TSD_005_threaded_stream_silence_and_gaps():
    """Device thread at 100 Hz, driver thread on MonotonicClock; stale 0.1 s, read timeout 0.02 s."""
    src = Source(0.02)
    dev, path = TorqueSensorDevice.open_pty(source=src, rate_hz=100.0, noise_nm=0.001, seed=1)
    clock = MonotonicClock()
    drv = SerialTorqueSensor(load_params({"port": path, "stale_after_s": 0.1, "timeout_s": 0.02}),
                             clock, threaded=True)
    drv.start()
    dev.start()
    try:
        got = []
        deadline = time.monotonic() + 3.0
        while len(got) < 20 and time.monotonic() < deadline:
            s = drv.read_torque()
            if s is not None:
                got.append(s)
            time.sleep(0.002)
        assert len(got) == 20
        seqs = [s.seq for s in got]
        assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
        assert all(b.t_s >= a.t_s for a, b in zip(got, got[1:], strict=False))
        assert sum(s.torque_nm for s in got) / len(got) == pytest.approx(0.02, abs=0.001)
        assert not drv.silent

        t0 = time.monotonic()
        dev.go_silent()
        assert wait_for(lambda: drv.silent, timeout_s=2.0)
        latency_s = time.monotonic() - t0
        # stated bound: stale_after_s + one read timeout + one device period + scheduling margin
        assert latency_s < 0.1 + 0.02 + 0.01 + 0.1
        assert latency_s > 0.1 - 0.011                # not before the last frame is stale_after_s old
        assert drv.counters["timeouts"] == 1

        dev.resume()
        assert wait_for(lambda: not drv.silent, timeout_s=2.0)
        dev.corrupt_next_crc()
        dev.inject_garbage(300)
        n = drv.counters["frames"]
        assert wait_for(lambda: drv.counters["frames"] >= n + 10, timeout_s=2.0)
    finally:
        dev.stop()
        time.sleep(0.05)
        drv.stop()
        dev.close()
    c = drv.counters
    assert c["crc_errors"] <= 1 and c["serial_errors"] == 0
    # the driver was listening before the first frame, so every sequence number the device used
    # up is either received or counted as a gap (the silent period and the corrupted frame)
    assert c["frames"] + c["gaps"] == dev.counters["samples"]
    assert c["gaps"] >= dev.counters["frames_suppressed"] >= 5


def test_TSD_002_socket_url_loopback():
    """Any pyserial URL works: the device streams over a loopback TCP socket (socket://)."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    conns = []
    accepted = threading.Event()

    def accept():
        conn, _ = srv.accept()
        conns.append(conn)
        accepted.set()

    threading.Thread(target=accept, daemon=True).start()
    clock = SimClock()
    drv = SerialTorqueSensor(load_params({"port": f"socket://127.0.0.1:{port}"}), clock,
                             threaded=False)
    drv.start()
    try:
        assert accepted.wait(2.0)
        dev = TorqueSensorDevice(conns[0].sendall, Source(-0.04))
        for _ in range(5):
            clock.advance(0.01)
            dev.emit_once(clock.now_s())
        assert wait_for(lambda: drv.counters["frames"] >= 5, step=drv.poll)
        s = drv.read_torque()
        assert s.seq == 4 and s.torque_nm == pytest.approx(-0.04, rel=1e-6)
    finally:
        drv.stop()
        for c in conns:
            c.close()
        srv.close()
