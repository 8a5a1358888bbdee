"""NSP serial wheel backend (drivers/nsp_wheel.py) against the NSP wheel emulator (sim/nsp_wheel_device.py).

Lockstep (in-process, ``NspWheelDevice.loopback``) for exact comparisons and fault timing; a real
pty with both sides threaded for the wire path. Poll rate 50 Hz (T = 20 ms) throughout.
"""
from __future__ import annotations

import math
import time

import pytest
import serial
from rwdither.drivers.base import DriverError, WheelBackend
from rwdither.drivers.nsp import NspDecoder, NspTable, Packet, encode_packet
from rwdither.drivers.nsp_wheel import NspWheel, SerialWheelParams, bus_budget
from rwdither.fsw import config
from rwdither.fsw.clock import MonotonicClock, SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import SampleStatus, WheelCommand
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec, NspWheelDevice
from rwdither.sim.wheel import WheelModel

CFG = config.load()
WHEEL = CFG.wheel
TACH = CFG.tach_format()
TABLE = NspTable.load()
T = 0.02                      # 50 Hz poll period
LIMIT_NM = 0.2
WRITE_MODE = TABLE.command("write_mode")


def params(**over) -> SerialWheelParams:
    return SerialWheelParams.from_mapping({"port": "loopback", "torque_limit_nm": LIMIT_NM, **over})


def lockstep(rate_rad_s: float = 5.0, **over):
    clk = SimClock()
    dev = NspWheelDevice(None, WHEEL, TABLE, rate_rad_s=rate_rad_s)
    tap = dev.loopback(clk)
    w = NspWheel(params(**over), TABLE, TACH, clk, threaded=False, transport=tap)
    return clk, dev, tap, w


def wire_requests(chunks: list[bytes]) -> list[Packet]:
    """Decode every byte string the backend wrote, with a fresh decoder (nothing is trusted)."""
    d = NspDecoder()
    out: list[Packet] = []
    for c in chunks:
        out += d.feed(c)
    assert d.bad_frames == 0
    return out


def torque_setpoints(pkts: list[Packet]) -> list[tuple[str, float]]:
    return [TABLE.unpack_mode(p.data) for p in pkts if p.command == WRITE_MODE]


# ---------------------------------------------------------------------------------------------
# tables and budget
# ---------------------------------------------------------------------------------------------

def test_NSW_000_params_defaults_and_validation_name_the_field():
    p = params()
    assert (p.baudrate, p.poll_hz, p.address) == (115200, 50.0, 0x20)
    for over, needle in [({"poll_hz": 10.0}, "serial_wheel.poll_hz"),
                         ({"poll_hz": 120.0}, "serial_wheel.poll_hz"),
                         ({"reply_timeout_s": 0.011}, "serial_wheel.reply_timeout_s"),
                         ({"silent_timeout_s": 0.01}, "serial_wheel.silent_timeout_s"),
                         ({"torque_limit_nm": -1.0}, "serial_wheel.torque_limit_nm")]:
        with pytest.raises(ConfigError) as e:
            params(**over)
        assert needle in str(e.value)
    with pytest.raises(ConfigError, match="serial_wheel.port: missing"):
        SerialWheelParams.from_mapping({"torque_limit_nm": 0.1})


def test_NSW_008_bus_budget_at_115200_8n1():
    # write_mode: 3 + 5 + 2 = 10 content bytes + 2 END; ACK 5 + 2; telemetry request 5 + 2; reply 15 + 2
    b = bus_budget(TABLE, 115200)
    assert (b["request_bytes"], b["reply_bytes"], b["total_bytes"]) == (19, 24, 43)
    assert b["poll_time_s"] == pytest.approx(43 * 10 / 115200)        # 3.73 ms
    assert b["max_poll_hz"] == pytest.approx(115200 / 430)             # 268 Hz
    w = bus_budget(TABLE, 115200, worst_case=True)                     # every content byte escaped
    assert w["total_bytes"] == 2 * 35 + 8 and w["max_poll_hz"] > 100   # 147 Hz: 100 Hz fits even so


# ---------------------------------------------------------------------------------------------
# boot and stop
# ---------------------------------------------------------------------------------------------

def test_NSW_001_boot_sequence_and_torque_mode():
    clk, dev, tap, w = lockstep()
    assert isinstance(w, WheelBackend)
    assert not dev.booted
    w.start()
    names = [TABLE.command_name(p.command) for p in wire_requests(tap.written)]
    assert names == ["ping", "init", "read_errors", "clear_errors", "write_mode"]
    assert dev.booted and dev.mode == "torque" and dev.setpoint_si == 0.0 and dev.errors == 0
    assert w.fault is None


def test_NSW_001_boot_fails_cleanly_on_a_silent_wheel_or_a_missing_port():
    clk, dev, tap, w = lockstep()
    dev.inject(FaultKind.DROP)
    with pytest.raises(DriverError, match="ping failed"):
        w.start()
    w2 = NspWheel(params(port="/nonexistent/tty-nsp"), TABLE, TACH, SimClock(), threaded=False)
    with pytest.raises(DriverError) as e:
        w2.start()
    assert e.value.__cause__ is not None and w2.counters["io_errors"] == 1
    w2.stop()                                  # safe after a failed start


def test_SIM_NSP_001_application_commands_nack_before_init():
    dev = NspWheelDevice(None, WHEEL, TABLE)
    d = NspDecoder()
    req = encode_packet(0x20, 0x11, TABLE.command("read_telemetry"))
    (nack,) = d.feed(dev.handle_bytes(req, 0.0))
    assert not nack.ack and nack.dest == 0x11 and nack.src == 0x20
    d.feed(dev.handle_bytes(encode_packet(0x20, 0x11, TABLE.command("init")), 0.0))
    (ack,) = d.feed(dev.handle_bytes(req, 0.0))
    assert ack.ack and len(ack.data) == TABLE.telemetry_bytes
    # another node's address is ignored (multi-drop bus)
    assert dev.handle_bytes(encode_packet(0x21, 0x11, TABLE.command("ping")), 0.0) == b""


def test_NSW_007_stop_commands_zero_then_idle_and_is_idempotent():
    clk, dev, tap, w = lockstep()
    w.start()
    w.write_command(WheelCommand(0.0, 0.1, 1))
    for k in range(1, 6):
        w.cycle_once(k * T)
    assert dev.mode == "torque" and dev.setpoint_si == pytest.approx(0.1)
    n = len(tap.written)
    w.stop()
    w.stop()
    assert torque_setpoints(wire_requests(tap.written[n:])) == [("torque", 0.0), ("idle", 0.0)]
    assert dev.mode == "idle"


# ---------------------------------------------------------------------------------------------
# reversal through zero, lockstep: exact against a direct WheelModel run
# ---------------------------------------------------------------------------------------------

def profile_nm(t_s: float) -> float:
    """A 5 Hz attitude-loop-like torque profile that drives the wheel from +5 rad/s through zero."""
    return -0.08 - 0.02 * math.sin(0.7 * t_s)


def test_NSW_002_reversal_through_zero_matches_direct_wheel_model_lockstep():
    """Held 5 Hz command + electronics dither at 50 Hz; truth vs a WheelModel driven directly by the
    same profile (setpoint quantized to the table's 1 uN-m LSB): agree within 1e-9 rad/s. Tach counts
    within 1 LSB of the direct run (telemetry carries 0.01 rpm)."""
    clk, dev, tap, w = lockstep(rate_rad_s=5.0)
    w.start()
    ref = WheelModel(WHEEL, rate_rad_s=5.0, dt_s=1e-3)
    amp, gamma = 0.014, 22.0
    lsb = TABLE.setpoint.torque_nm_per_lsb
    held = None
    prev_sp = 0.0                       # boot left the wheel in torque mode at 0 N-m
    signs, rates, max_err = [], [], 0.0
    for k in range(1, 226):             # 4.5 s
        t = k * T
        if k % 10 == 1:                 # 5 Hz flight software command
            held = WheelCommand(t, profile_nm(t), k, dither_enabled=True, dither_amplitude_nm=amp,
                                dither_freq_rad_s=gamma, dither_t0_s=0.2)
            w.write_command(held)
        ref.advance(T, prev_sp)         # the previous setpoint acted over [t - T, t)
        w.cycle_once(t)
        sp = held.torque_nm + amp * math.sin(gamma * (t - 0.2))
        prev_sp = round(sp / lsb) * lsb
        assert w.last_setpoint_nm == pytest.approx(sp, abs=1e-15)
        max_err = max(max_err, abs(dev.wheel.rate_rad_s - ref.rate_rad_s))
        s = w.read_tach()
        assert s.status is SampleStatus.OK and s.seq == k and s.t_s == t
        c_ref, sign_ref = TACH.encode(ref.rate_rad_s)
        assert abs(s.counts - c_ref) <= 1
        if s.counts >= 2:
            assert s.sign == sign_ref
        signs.append(s.sign)
        rates.append(ref.rate_rad_s)
        tq = w.read_drive_torque()
        assert tq is not None and tq.torque_nm == pytest.approx(dev.wheel.motor_torque_nm, abs=2.5e-5)
    assert max_err < 1e-9
    assert rates[0] > 4.5 and rates[-1] < -3.5            # it went through zero
    assert signs[0] == 0 and signs[-1] == 1
    assert w.fault is None and w.counters["timeouts"] == 0 and w.counters["crc_errors"] == 0


# ---------------------------------------------------------------------------------------------
# torque limit on the wire
# ---------------------------------------------------------------------------------------------

def test_NSW_003_torque_above_limit_never_encoded():
    clk, dev, tap, w = lockstep(rate_rad_s=0.0)
    w.start()
    cmds = [WheelCommand(0, 10.0, 1), WheelCommand(0, -10.0, 2), WheelCommand(0, float("nan"), 3),
            WheelCommand(0, float("inf"), 4), WheelCommand(0, -float("inf"), 5),
            WheelCommand(0, 0.19, 6, dither_enabled=True, dither_amplitude_nm=5.0, dither_freq_rad_s=9.0),
            WheelCommand(0, LIMIT_NM + 1e-7, 7), WheelCommand(0, 10.0, 8, enable=False)]
    k = 0
    for cmd in cmds:
        w.write_command(cmd)
        for _ in range(12):
            k += 1
            w.cycle_once(k * T)
    sps = torque_setpoints(wire_requests(tap.written))
    torques = [v for m, v in sps if m == "torque"]
    assert len(torques) == 1 + 12 * len(cmds)
    assert max(abs(v) for v in torques) <= LIMIT_NM
    # the clamp engaged (200000 LSB of 1 uN-m on the wire), not a silent zero
    assert max(torques) == pytest.approx(LIMIT_NM) and min(torques) == pytest.approx(-LIMIT_NM)
    assert all(v == 0.0 for v in torques[1 + 12 * 2: 1 + 12 * 4])   # NaN and +inf -> 0 (counted)
    assert all(v == 0.0 for v in torques[-12:])                       # enable=False
    assert w.counters["nonfinite_commands"] == 36 and w.counters["torque_clamps"] > 24
    # the device's own record of what reached it agrees
    assert max(abs(dev_sp) for _, dev_sp in
               (TABLE.unpack_mode(p.data) for _, p in dev.requests if p.command == WRITE_MODE)) <= LIMIT_NM


# ---------------------------------------------------------------------------------------------
# faults: detected within a stated number of cycles, counted, zero torque
# ---------------------------------------------------------------------------------------------

# (fault, expected fault, expected detail, counter that counts it, cycles to detect, tach status)
# errors: max_consecutive_errors (5) failed cycles. silent: ceil(silent_timeout_s * poll_hz) = 5 cycles
# without a byte. stuck: the first frozen block is still a fresh sample, so one cycle more (6).
FAULTS = {
    "drop": (dict(kind=FaultKind.DROP, commands=("read_telemetry",)), "errors", "timeout", "timeouts", 5,
             SampleStatus.TIMEOUT),
    "corrupt_crc": (dict(kind=FaultKind.CORRUPT_CRC), "errors", "crc", "crc_errors", 5, SampleStatus.ERROR),
    "delay": (dict(kind=FaultKind.DELAY, delay_s=0.03), "errors", "timeout", "timeouts", 5,
              SampleStatus.TIMEOUT),
    "nack": (dict(kind=FaultKind.NACK), "errors", "nack", "nacks", 5, SampleStatus.ERROR),
    "stuck": (dict(kind=FaultKind.STUCK), "errors", "stale", "stale_telemetry", 6, SampleStatus.STALE),
    "silent": (dict(kind=FaultKind.DROP), "silent", "timeout", "timeouts", 5, SampleStatus.TIMEOUT),
}


@pytest.mark.parametrize("name", list(FAULTS))
def test_NSW_006_persistent_fault_detected_counted_and_ends_in_zero_torque(name):
    spec, reason, detail, counter, max_cycles, status = FAULTS[name]
    clk, dev, tap, w = lockstep(rate_rad_s=3.0)
    w.start()
    w.write_command(WheelCommand(0.0, 0.1, 1, dither_enabled=True, dither_amplitude_nm=0.014,
                                 dither_freq_rad_s=22.0))
    for k in range(1, 21):
        w.cycle_once(k * T)
    assert w.fault is None
    before = dict(w.counters)
    t_f = 20 * T + T / 2
    dev.inject(FaultSpec(start_s=t_f, **spec))
    detected_at = None
    for k in range(21, 60):
        w.cycle_once(k * T)                       # never raises
        if w.fault is not None and detected_at is None:
            detected_at = k - 20
            n_wire = len(tap.written)
            assert w.read_tach().status is status
    assert detected_at is not None and detected_at <= max_cycles, detected_at
    assert (w.fault, w.fault_detail) == (reason, detail)
    assert w.counters[counter] - before[counter] >= detected_at - (1 if name == "stuck" else 0)
    assert w.counters["faults"] == 1
    # from detection on, every setpoint on the wire is idle at 0 N-m
    after = torque_setpoints(wire_requests(tap.written[n_wire - 1:]))   # from the trip's own idle on
    assert after and all(sp == ("idle", 0.0) for sp in after)
    assert w.last_setpoint_nm == 0.0
    # the wheel produces no torque: at once if it still accepts commands, else by its own watchdog
    for k in range(60, 60 + int(dev.command_timeout_s / T) + 2):
        w.cycle_once(k * T)
    assert dev.mode == "idle" and dev.wheel.motor_torque_nm == 0.0


@pytest.mark.parametrize("name", list(FAULTS))
def test_NSW_005_transient_fault_is_counted_and_survived(name):
    spec, reason, detail, counter, _, _ = FAULTS[name]
    clk, dev, tap, w = lockstep(rate_rad_s=3.0)
    w.start()
    w.write_command(WheelCommand(0.0, 0.05, 1))
    for k in range(1, 11):
        w.cycle_once(k * T)
    before = dict(w.counters)
    dev.inject(FaultSpec(start_s=10 * T + T / 2, count=2, **spec))
    for k in range(11, 31):
        w.cycle_once(k * T)
    assert w.fault is None
    assert w.counters[counter] > before[counter]
    assert w.read_tach().status is SampleStatus.OK
    assert dev.mode == "torque" and dev.setpoint_si == pytest.approx(0.05)


def test_NSW_006_clear_fault_resumes_torque():
    clk, dev, tap, w = lockstep()
    w.start()
    w.write_command(WheelCommand(0.0, 0.05, 1))
    spec = dev.inject(FaultKind.NACK, start_s=0.1, end_s=0.5)
    k = 0
    while w.fault is None:
        k += 1
        w.cycle_once(k * T)
    assert spec.kind is FaultKind.NACK and w.fault == "errors"
    while (k + 1) * T < 0.5:
        k += 1
        w.cycle_once(k * T)
    w.clear_fault()
    for _ in range(3):
        k += 1
        w.cycle_once(k * T)
    assert w.fault is None and dev.mode == "torque" and dev.setpoint_si == pytest.approx(0.05)


class FlakyTransport:
    """Wraps a transport: raises on some writes and reads, injects garbage; then behaves."""

    realtime = False

    def __init__(self, inner, bad_until: int) -> None:
        self.inner, self.n, self.bad_until = inner, 0, bad_until

    def write(self, data: bytes) -> None:
        self.n += 1
        if self.n < self.bad_until and self.n % 3 == 0:
            raise OSError(5, "Input/output error")
        self.inner.write(data)

    def read(self, timeout_s: float) -> bytes:
        if self.n < self.bad_until and self.n % 5 == 0:
            raise OSError(11, "Resource temporarily unavailable")
        data = self.inner.read(timeout_s)
        if self.n < self.bad_until and self.n % 7 == 0:
            data = b"\x00\xdb\x41garbage\xc0" + data
        return data

    def close(self) -> None:
        self.inner.close()


def test_NSW_005_loop_never_raises_on_io_errors_and_garbage():
    clk = SimClock()
    dev = NspWheelDevice(None, WHEEL, TABLE, rate_rad_s=1.0)
    flaky = FlakyTransport(dev.loopback(clk), bad_until=0)
    w = NspWheel(params(max_consecutive_errors=1000, silent_timeout_s=100.0), TABLE, TACH, clk,
                 threaded=False, transport=flaky)
    w.start()
    flaky.bad_until = 10**9
    w.write_command(WheelCommand(0.0, 0.05, 1))
    for k in range(1, 301):
        w.cycle_once(k * T)
    assert w.counters["io_errors"] > 50
    assert w.counters["slip_errors"] + w.counters["crc_errors"] + w.counters["short_frames"] > 10
    assert w.counters["internal_errors"] == 0
    assert w.read_tach().seq > 100           # most cycles still got telemetry
    flaky.bad_until = 0
    for k in range(301, 311):
        w.cycle_once(k * T)
    assert w.read_tach().status is SampleStatus.OK


# ---------------------------------------------------------------------------------------------
# device emulator details
# ---------------------------------------------------------------------------------------------

def test_SIM_NSP_002_watchdog_idles_a_wheel_whose_host_went_quiet():
    dev = NspWheelDevice(None, WHEEL, TABLE, rate_rad_s=2.0, command_timeout_s=0.3)
    d = NspDecoder()
    dev.handle_bytes(encode_packet(0x20, 0x11, TABLE.command("init")), 0.0)
    d.feed(dev.handle_bytes(encode_packet(0x20, 0x11, WRITE_MODE, data=TABLE.pack_mode("torque", 0.1)), 0.0))
    dev.advance_to(0.29)
    assert dev.mode == "torque"
    dev.advance_to(0.5)
    assert dev.mode == "idle" and dev.counters["watchdog_trips"] == 1
    assert dev.errors & TABLE.error_bit("watchdog")
    # the trip happened at 0.3 s: compare with a wheel driven 0.3 s at 0.1 N-m then 0.2 s coasting
    ref = WheelModel(WHEEL, rate_rad_s=2.0, dt_s=1e-3)
    ref.advance(0.3, 0.1)
    ref.advance(0.2, 0.0)
    assert dev.wheel.rate_rad_s == pytest.approx(ref.rate_rad_s, abs=1e-12)


def test_SIM_NSP_003_speed_mode_converges():
    dev = NspWheelDevice(None, WHEEL, TABLE, rate_rad_s=0.0, command_timeout_s=10.0)
    dev.handle_bytes(encode_packet(0x20, 0x11, TABLE.command("init")), 0.0)
    dev.handle_bytes(encode_packet(0x20, 0x11, WRITE_MODE, data=TABLE.pack_mode("speed", 10.0)), 0.0)
    dev.advance_to(8.0)
    # P loop against drag D*w + coulomb: steady error e = (D w + beta2) / kp
    e = (WHEEL.viscous_nm_s_rad * 10.0 + WHEEL.beta2_nm) / dev.speed_kp_nm_per_rad_s
    w_ss = 10.0 - e / (1 + WHEEL.viscous_nm_s_rad / dev.speed_kp_nm_per_rad_s)
    assert dev.wheel.rate_rad_s == pytest.approx(w_ss, rel=0.02)


# ---------------------------------------------------------------------------------------------
# over a real pty, both sides threaded
# ---------------------------------------------------------------------------------------------

@pytest.fixture
def pty_wheel():
    made = []

    def make(rate_rad_s: float, **over):
        dev, path = NspWheelDevice.open_pty(WHEEL, baudrate=115200, rate_rad_s=rate_rad_s)
        dev.start()
        clock = MonotonicClock()
        w = NspWheel(params(port=path, **over), TABLE, TACH, clock, threaded=True)
        made.append((w, dev))
        return dev, w, clock

    yield make
    for w, dev in made:
        w.stop()
        dev.stop()


def replay_device_log(dev: NspWheelDevice, rate0: float) -> WheelModel:
    """A direct WheelModel run driven by the write_mode setpoints the device accepted, at the device
    times it accepted them (device times are its own clock: the wire's timing is what it was)."""
    ref = WheelModel(WHEEL, rate_rad_s=rate0, dt_s=dev.dt_s)
    tq = 0.0
    for t_s, p in list(dev.requests):
        if p.command != WRITE_MODE:
            continue
        seg = t_s - ref.t_s
        if seg >= dev.dt_s / 2:
            ref.advance(seg, tq)
        mode, v = TABLE.unpack_mode(p.data)
        tq = v if mode == "torque" else 0.0
    seg = dev.wheel.t_s - ref.t_s
    if seg >= dev.dt_s / 2:
        ref.advance(seg, tq)
    return ref


def test_NSW_002_reversal_through_zero_over_a_pty(pty_wheel):
    """Real time, 50 Hz, 2.2 s under -0.12 N-m from +3 rad/s (zero crossing near 1.0 s).
    Truth agrees with a direct WheelModel run of the setpoints that crossed the wire within 1e-9
    rad/s; the backend's tach tracks the truth within 1 LSB + the change over two poll periods."""
    dev, w, clock = pty_wheel(3.0)
    w.start()
    w.write_command(WheelCommand(0.0, -0.12, 1))
    samples = []
    t_end = time.monotonic() + 2.2
    while time.monotonic() < t_end:
        s = w.read_tach()
        if not samples or s.seq != samples[-1][0].seq:
            truth = dev.wheel.rate_rad_s
            samples.append((s, truth, clock.now_s() - s.t_s))      # age of the sample when seen
        time.sleep(0.005)
    w.stop()
    dev.stop()
    ref = replay_device_log(dev, 3.0)
    assert abs(ref.rate_rad_s - dev.wheel.rate_rad_s) < 1e-9
    assert dev.wheel.rate_rad_s < -1.5                       # reversed
    ok = [x for x in samples if x[0].status is SampleStatus.OK]
    assert len(ok) > 50                                      # ~110 expected at 50 Hz
    slope = (0.12 + WHEEL.beta2_nm) / WHEEL.inertia_kg_m2 + 0.1   # |dw/dt| bound, rad/s^2
    for s, truth, age_s in ok:
        # telemetry is sampled within one period of the cycle start s.t_s; the truth was read later
        assert abs(TACH.decode(s.counts, s.sign) - truth) <= TACH.lsb_rad_s + slope * (age_s + T) + 1e-3
    assert ok[0][0].sign == 0 and ok[-1][0].sign == 1
    assert w.fault is None
    assert all(abs(v) <= LIMIT_NM for m, v in
               (TABLE.unpack_mode(p.data) for _, p in dev.requests if p.command == WRITE_MODE))


def test_NSW_006_silent_wheel_detected_over_a_pty(pty_wheel):
    """silent_timeout_s = 0.1 s decides here (max_consecutive_errors raised so that a reply still in
    flight when the fault starts cannot make it an 'errors' fault on a loaded machine)."""
    dev, w, _ = pty_wheel(1.0, max_consecutive_errors=50)
    w.start()
    w.write_command(WheelCommand(0.0, 10.0, 1))              # also: above the limit
    time.sleep(0.1)
    dev.inject(FaultKind.DROP)
    t0 = time.monotonic()
    while w.fault is None and time.monotonic() - t0 < 2.0:
        time.sleep(0.005)
    t_detect = time.monotonic() - t0
    assert w.fault == "silent"
    # silent_timeout_s + a real-time scheduling margin for a shared 2-core host (the exact bound in
    # cycles is checked in lockstep by test_NSW_006_persistent_fault_detected_counted_and_ends_in_zero_torque)
    assert t_detect < 0.1 + 0.9
    assert w.last_setpoint_nm == 0.0
    while dev.mode != "idle" and time.monotonic() - t0 < 2.0:
        time.sleep(0.01)
    assert dev.mode == "idle"                                # the device's own watchdog
    sps = [TABLE.unpack_mode(p.data) for _, p in dev.requests if p.command == WRITE_MODE]
    assert max(abs(v) for _, v in sps) <= LIMIT_NM
    assert sps[-1] == ("idle", 0.0)                          # what the backend sends once faulted


def test_NSW_001_pyserial_client_talks_to_the_pty_emulator():
    dev, path = NspWheelDevice.open_pty(WHEEL)
    dev.start()
    try:
        with serial.Serial(path, 115200, timeout=0.5) as s:
            t0 = time.monotonic()
            s.write(encode_packet(0x20, 0x11, TABLE.command("ping")))
            d = NspDecoder()
            pkts: list[Packet] = []
            while not pkts and time.monotonic() - t0 < 1.0:
                pkts = d.feed(s.read(max(1, s.in_waiting)))
            elapsed = time.monotonic() - t0
        assert pkts and pkts[0].ack and pkts[0].data.startswith(b"rwdither")
        # not before the wire time of request (7 bytes) + reply at 115200 baud
        assert elapsed >= (7 + len(encode_packet(0x11, 0x20, 0, False, True, pkts[0].data))) * 10 / 115200
    finally:
        dev.stop()
