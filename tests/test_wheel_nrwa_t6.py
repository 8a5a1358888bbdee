"""Wheel profile ``nrwa-t6``: the NewSpace NRWA-T6 codec and driver (drivers/nrwa_t6.py) against its
emulator (sim/nrwa_t6_device.py), the ICD's example frames (tests/data/nrwa_t6_icd_frames.txt) and
the public emulator project's examples (tests/data/nrwa_t6_spec_examples.txt); the bench through the
profile, in lockstep and as two processes.

Lockstep (``NrwaT6Device.loopback``) at a 50 Hz poll (T = 20 ms) unless said otherwise.
"""
from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import pytest
import sliplib
import yaml
from emulator_proc import REPO, start_emulator
from hypothesis import example, given, settings
from hypothesis import strategies as st
from rwdither.drivers import nrwa_t6 as t6
from rwdither.drivers.base import DriverError
from rwdither.drivers.nsp import NspDecoder, crc16, encode_packet
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import SampleStatus, WheelCommand
from rwdither.harness import wheel_nrwa_t6 as profile
from rwdither.sim.nrwa_t6_device import NrwaT6Device
from rwdither.sim.nsp_wheel_device import FaultKind, NspWheelDevice

DATA = Path(__file__).parent / "data"
CFG = config.load()
WHEEL = CFG.wheel
TACH = CFG.tach_format()
T = 0.02
LIMIT_NM = 0.2


def params(**over):
    return t6.params({"port": "loopback", "torque_limit_nm": LIMIT_NM, **over})


def lockstep(rate_rad_s: float = 5.0, **over):
    clk = SimClock()
    dev = NrwaT6Device(None, WHEEL, rate_rad_s=rate_rad_s)
    tap = dev.loopback(clk)
    w = t6.NrwaT6Wheel(params(**over), TACH, clk, threaded=False, transport=tap)
    return clk, dev, tap, w


def wire(chunks: list[bytes]):
    """Every telecommand the driver wrote, decoded afresh (nothing trusted)."""
    d = t6.decoder()
    out = []
    for c in chunks:
        out += d.feed(c)
    assert d.bad_frames == 0
    return out


def names(pkts) -> list[str]:
    return [t6.COMMAND_NAMES[p.command] for p in pkts]


def icd_frames() -> dict[str, tuple[int, int, int, bytes, str]]:
    out = {}
    for line in (DATA / "nrwa_t6_icd_frames.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        table, dest, src, ctrl, data, *what = line.split()
        raw = b"" if data == "-" else bytes.fromhex(data[2:].rjust(len(data[2:]) + len(data[2:]) % 2, "0"))
        out[table] = (int(dest, 16), int(src, 16), int(ctrl, 2), raw, " ".join(what))
    return out


ICD_COMMANDS = {"Table-12-2": "ping", "Table-12-5": "peek", "Table-12-10": "poke",
                "Table-12-12": "application_telemetry", "Table-12-26": "application_command",
                "Table-12-27": "application_command", "Table-12-28": "clear_fault",
                "Table-12-30": "configure_protection", "Table-12-31": "trip_lcl"}


def spec_examples() -> list[tuple[str, str, str]]:
    rows = []
    for line in (DATA / "nrwa_t6_spec_examples.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            kind, inp, *rest = line.split(None, 2)
            rows.append((kind, inp, rest[0] if rest else ""))
    return rows


# ---------------------------------------------------------------------------------------------
# the wire: golden frames from the ICD and SPEC.md
# ---------------------------------------------------------------------------------------------
def test_T6_001_icd_example_frames_decode_and_encode_byte_for_byte():
    """Each ICD example, framed with its computed CRC, decodes to the command the ICD names, with the
    A bit as the ACK; the driver's encoder gives the same bytes for the telecommands it sends."""
    frames = icd_frames()
    assert len(frames) == 9
    d = t6.decoder()
    for table, (dest, src, ctrl, data, what) in frames.items():
        body = bytes((dest, src, ctrl)) + data
        (pkt,) = d.feed(b"\xc0" + sliplib.encode(body + crc16(body).to_bytes(2, "little")) + b"\xc0")
        assert (pkt.dest, pkt.src, pkt.control, pkt.data) == (dest, src, ctrl, data), table
        assert pkt.poll and pkt.ack == bool(ctrl & 0x20), table
        assert t6.COMMAND_NAMES[pkt.command] == ICD_COMMANDS[table], (table, what)
    # the telecommands the driver sends (A clear, to 0x01 from 0x11) are the ICD's bytes
    for table, name in (("Table-12-5", "peek"), ("Table-12-12", "application_telemetry"),
                        ("Table-12-26", "application_command"), ("Table-12-30", "configure_protection"),
                        ("Table-12-31", "trip_lcl")):
        dest, src, ctrl, data, _ = frames[table]
        body = bytes((dest, src, ctrl)) + data
        assert t6.encode(dest, name, data) == b"\xc0" + sliplib.encode(body + crc16(body).to_bytes(2, "little")) \
            + b"\xc0", table
    assert d.bad_frames == 0 and d.counters["frames"] == 9


def test_T6_002_application_payloads_big_endian_peek_poke_words_and_crc_little_endian():
    """Table 12-26's CURRENT command is 1000 mA only read big-endian (0x0FA00000 = 1000 x 2^18); the
    CLEAR-FAULT and CONFIGURE-PROTECTION examples name bits 0 and 2 read the same way; a PEEK word
    and the CRC are little-endian (SPEC.md §16.1)."""
    f = icd_frames()
    mode, si, debug = t6.unpack_command(f["Table-12-26"][3])
    assert (mode, si, debug) == ("current", pytest.approx(1.0, abs=1e-12), True)
    assert t6.pack_command("current", 1.0)[1:] == f["Table-12-26"][3][1:]
    assert t6.unpack_mask(f["Table-12-28"][3]) == 1 << 0 and t6.FAULT_BITS[0] == "motor drive fault"
    assert t6.unpack_mask(f["Table-12-30"][3]) == 1 << 2
    assert f["Table-12-27"][3] == bytes((0x81,))          # the reply carries the control-mode register
    rows = spec_examples()
    (word,) = [r for r in rows if r[0] == "word"]
    assert t6.unpack_word(bytes.fromhex(word[2].split()[0])) == int(word[1], 16)
    assert t6.pack_poke(0x01, int(word[1], 16))[1:] == bytes.fromhex("78563412")
    (crcle,) = [r for r in rows if r[0] == "crcle"]
    body = b"\x11\x01\xa0"
    assert encode_packet(0x11, 0x01, 0, True, True, b"", ack_bit=0x20)[-3:-1] == crc16(body).to_bytes(2, "little")
    assert int(crcle[1], 16).to_bytes(2, "little") == bytes.fromhex(crcle[2].split()[0])
    crcs = [(inp, rest) for kind, inp, rest in rows if kind == "crc"]
    assert len(crcs) == 5
    for inp, rest in crcs:
        assert crc16(b"" if inp == "-" else bytes.fromhex(inp)) == int(rest.split()[0], 16), (inp, rest)
    (modes,) = [(inp, rest) for kind, inp, rest in rows if kind == "mode"]
    assert [t6.MODES[m] for m in modes[0].split(",")] == [int(x, 16) for x in modes[1].split()[0].split(",")]
    (size,) = [(inp, rest) for kind, inp, rest in rows if kind == "size"]
    assert t6.BLOCKS[size[0]][1] == int(size[1].split()[0])
    (ping,) = [rest for kind, _, rest in rows if kind == "ping"]
    (reply,) = t6.decoder().feed(NrwaT6Device(None, WHEEL).handle_bytes(t6.encode(0x01, "ping"), 0.0))
    assert len(reply.data) == 5 and reply.data[:1] == bytes.fromhex(ping.split()[0][:2])


def test_T6_002_q_formats_round_trip_within_one_lsb():
    for mode, si in (("torque", 0.123456), ("speed", -314.0), ("current", -7.5)):
        back = t6.unpack_command(t6.pack_command(mode, si))[1]
        assert back == pytest.approx(si, abs=t6.setpoint_lsb_si(mode))
    s = t6.Standard(1, 1 << 5, 0x01, 1234, -3, 1.25, -2.5, -100.0 * t6.RPM)
    back = t6.unpack_standard(t6.pack_standard(s))
    assert back.faults == 1 << 5 and back.mode == "current" and back.current_a == pytest.approx(-2.5, abs=2.5e-7)
    assert back.speed_rad_s == pytest.approx(-100.0 * t6.RPM, abs=t6.RPM / 256)


# ---------------------------------------------------------------------------------------------
# parsers: any bytes
# ---------------------------------------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=40))
def test_T6_003_payload_parsers_take_any_bytes(data):
    """Every payload parser returns a value or raises T6ProtocolError (a ValueError) only."""
    for fn in (t6.unpack_command, t6.unpack_standard, t6.unpack_diag_general, t6.unpack_mask, t6.unpack_word):
        try:
            fn(data)
        except t6.T6ProtocolError:
            pass


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(["torque", "speed", "current", "idle"]),
       st.floats(allow_nan=True, allow_infinity=True, width=64),
       st.one_of(st.none(), st.floats(min_value=0.0, max_value=1e6)))
@example("torque", 1e308, None)          # finite, but beyond any word once scaled: saturates
def test_T6_003_pack_command_never_raises_and_never_exceeds_the_limit(mode, si, limit):
    data = t6.pack_command(mode, si, limit)
    got_mode, back, _ = t6.unpack_command(data)
    assert len(data) == 5 and got_mode == mode
    if limit is not None and mode != "idle":
        assert abs(back) <= limit + 1e-12


@settings(max_examples=100, deadline=None)
@given(st.lists(st.binary(max_size=60), max_size=8))
def test_T6_004_emulator_and_driver_survive_any_bytes_and_count_them(chunks):
    """Any byte stream into the emulator: no exception, and every frame candidate is a request, a
    foreign frame or a counted bad frame; the driver fed the same as replies never raises either."""
    dev = NrwaT6Device(None, WHEEL)
    for k, c in enumerate(chunks):
        dev.handle_bytes(c, 0.001 * k)
    d = dev.decoder
    assert d.counters["internal_errors"] == 0
    assert d.counters["frames"] == dev.counters["requests"] + dev.counters["foreign"] + dev.counters["unpowered"]
    clk = SimClock()

    class Garbage:
        realtime = False

        def __init__(self):
            self.q = list(chunks)

        def write(self, data):
            pass

        def read(self, timeout_s):
            return self.q.pop(0) if self.q else b""

        def close(self):
            pass

    w = t6.NrwaT6Wheel(params(), TACH, clk, threaded=False, transport=Garbage())
    w._open = lambda: None          # no boot: straight to the poll, as after a boot that went well
    w.start()
    for k in range(1, 4):
        w.cycle_once(k * T)
    assert w.counters["cycle_errors"] == 0 and w.counters["internal_errors"] == 0
    c = w.counters
    assert c["replies"] == c["acks"] + c["nacks"]


# ---------------------------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------------------------
def test_T6_010_boot_sequence_and_current_mode():
    clk, dev, tap, w = lockstep()
    dev.set_fault_bits(1 << 12)              # a CRC error latched before this session
    w.start()
    pkts = wire(tap.written)
    assert names(pkts) == ["ping", "application_telemetry", "clear_fault", "configure_protection", "peek",
                           "application_command"]
    assert pkts[1].data == b"\x00" and t6.unpack_mask(pkts[2].data) == 1 << 12
    assert t6.unpack_mask(pkts[3].data) == 0 and pkts[4].data == bytes((0x1C,))
    assert t6.unpack_command(pkts[5].data)[:2] == ("current", 0.0)
    assert w.device_info == bytes((6, 1, 1, 0, 0)) and w.counters["boot_faults_cleared"] == 1
    assert w.kt_nm_per_a == pytest.approx(dev.kt_nm_per_a, rel=1e-6)
    assert dev.fault_register == 0 and dev.mode == "current"
    w.stop()


def test_T6_011_refuses_an_rwdither_nsp_wheel_at_boot_in_one_line():
    """An rwdither-nsp wheel at the NRWA-T6's address answers PING with the ACK in bit 6: refused."""
    clk = SimClock()
    other = NspWheelDevice(None, WHEEL, address=0x01)
    w = t6.NrwaT6Wheel(params(), TACH, clk, threaded=False, transport=other.loopback(clk))
    with pytest.raises(DriverError) as e:
        w.start()
    msg = str(e.value)
    assert "\n" not in msg and "another dialect" in msg and "bit 6" in msg and "rwdither-nsp" in msg, msg
    assert other.counters["requests"] == 1 and other.mode == "idle"          # never driven


def test_T6_011_refuses_a_sinclair_rw4_12_wheel_at_boot_in_one_line():
    """A wheel that ACKs in bit 5 but answers PING with an ASCII string (the RW4-12 dialect, as its
    public driver reads it) and READ_FILE 0x07 with ``<Bf``: refused at PING, never commanded."""
    seen = []

    class Sinclair:
        realtime = False

        def __init__(self):
            self.out = b""
            self.dec = NspDecoder(ack_bit=0x20)

        def write(self, data):
            for p in self.dec.feed(data):
                seen.append(p.command)
                reply = b"RW4-12 NSP" if p.command == 0 else bytes((0,)) + struct.pack("<f", 1.0)
                self.out += encode_packet(p.src, p.dest, p.command, False, True, reply, ack_bit=0x20)

        def read(self, timeout_s):
            out, self.out = self.out, b""
            return out

        def close(self):
            pass

    w = t6.NrwaT6Wheel(params(), TACH, SimClock(), threaded=False, transport=Sinclair())
    with pytest.raises(DriverError) as e:
        w.start()
    msg = str(e.value)
    assert "\n" not in msg and "another dialect" in msg and "'RW4-12 NSP'" in msg and "5 bytes" in msg, msg
    assert seen == [0]


def test_T6_011_bench_against_a_wheel_of_another_dialect_exits_3_in_one_line(tmp_path, capsys):
    """``rwdither bench`` with an nrwa-t6 config against the rwdither-nsp emulator on a pty: exit 3."""
    from rwdither.tools.cli import main
    dev, port = NspWheelDevice.open_pty(WHEEL, address=0x01)
    dev.start()
    try:
        p = tmp_path / "b.yaml"
        p.write_text(yaml.safe_dump({"bench": {"wheel_bus": "serial"},
                                     "serial_wheel": {"port": port, "profile": "nrwa-t6", "torque_limit_nm": 0.5}}))
        rc = main(["bench", str(p), "--experiment", "reversal", "--out", str(tmp_path / "o")])
    finally:
        dev.stop()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and len(err) == 1 and "another dialect" in err[0], err
    assert dev.mode == "idle"


def test_T6_012_poll_commands_current_from_torque_clamped_and_tach_requantized():
    clk, dev, tap, w = lockstep(rate_rad_s=3.0)
    w.start()
    n0 = len(tap.written)
    w.write_command(WheelCommand(0.0, 0.15, 1))
    for k in range(1, 11):
        w.cycle_once(k * T)
    w.write_command(WheelCommand(0.0, -5.0, 1))              # beyond the 0.2 N-m limit
    for k in range(11, 21):
        w.cycle_once(k * T)
    pkts = wire(tap.written[n0:])
    cmds = [t6.unpack_command(p.data) for p in pkts if p.command == t6.COMMANDS["application_command"]]
    assert len(cmds) == 20 and all(m == "current" for m, _, _ in cmds)
    kt = w.kt_nm_per_a
    assert cmds[0][1] * kt == pytest.approx(0.15, abs=1e-6)
    assert all(abs(si) * kt <= LIMIT_NM + 1e-12 for _, si, _ in cmds)
    assert cmds[-1][1] * kt == pytest.approx(-LIMIT_NM, abs=1e-6) and w.counters["torque_clamps"] == 10
    # 50 Hz poll, DIAGNOSTIC-GENERAL every 0.1 s: 20 commands, 20 STANDARD, 4 DIAGNOSTIC requests
    blocks = [p.data for p in pkts if p.command == t6.COMMANDS["application_telemetry"]]
    assert blocks.count(b"\x00") == 20 and blocks.count(b"\x04") == 4
    s = w.read_tach()
    assert s.status is SampleStatus.OK and s.seq == 20
    assert (s.counts, s.sign) == TACH.encode(w.drive_rate_rad_s)
    assert w.drive_rate_rad_s == pytest.approx(dev.wheel.rate_rad_s, abs=t6.RPM / 256)
    assert w.read_drive_torque().torque_nm == pytest.approx(-LIMIT_NM, abs=1e-4)
    assert w.counters["mode_mismatches"] == 0 and w.fault is None
    w.stop()


def test_T6_013_a_fault_bit_latches_wheel_fault_and_only_the_operators_clear_clears_it():
    clk, dev, tap, w = lockstep()
    w.start()
    w.write_command(WheelCommand(0.0, 0.1, 1))
    for k in range(1, 6):
        w.cycle_once(k * T)
    dev.set_fault_bits(1 << 5)                                # overspeed fault: the drive goes high-Z
    n0 = len(tap.written)
    for k in range(6, 31):
        w.cycle_once(k * T)
    assert w.fault == "wheel_fault" and w.fault_detail == "overspeed fault" and w.latched_faults == 1 << 5
    pkts = wire(tap.written[n0:])
    assert "clear_fault" not in names(pkts)                   # never cleared by the driver itself
    later = [t6.unpack_command(p.data)[0] for p in pkts if p.command == t6.COMMANDS["application_command"]][1:]
    assert later and all(m == "idle" for m in later)
    assert dev.fault_register & (1 << 5) and w.counters["wheel_faults"] == 1 and w.counters["faults"] == 1
    n1 = len(tap.written)
    w.clear_fault()
    assert names(wire(tap.written[n1:])) == ["clear_fault"] and dev.fault_register & (1 << 5) == 0
    for k in range(31, 36):
        w.cycle_once(k * T)
    assert w.fault is None and dev.mode == "current" and w.counters["fault_clears"] == 1
    w.stop()


def test_T6_013_a_real_overspeed_trips_the_emulated_wheel_and_the_driver():
    """The overspeed threshold (POKE 0x06, UQ24.8 rpm, little-endian word) set just above the wheel's
    speed: driven faster, the wheel latches fault bit 5 and goes high-Z; the driver latches."""
    clk, dev, tap, w = lockstep(rate_rad_s=1.0)
    w.start()
    limit_rpm = 3.0 / t6.RPM
    assert w._transact("poke", t6.pack_poke(0x06, round(limit_rpm * 256)))[0] == "ok"
    out, pkt = w._transact("peek", t6.pack_peek(0x06))
    assert out == "ok" and t6.unpack_word(pkt.data) == round(limit_rpm * 256)
    w.write_command(WheelCommand(0.0, 0.2, 1))
    for k in range(1, 200):
        w.cycle_once(k * T)
        if w.fault:
            break
    assert w.fault == "wheel_fault" and "overspeed fault" in w.fault_detail
    assert dev.counters["overspeed_faults"] == 1 and dev._drive_torque_nm() == 0.0
    w.stop()


def test_T6_014_stuck_telemetry_goes_stale_then_errors():
    """STANDARD carries no counter: DIAGNOSTIC-GENERAL's uptime is the freshness. Frozen telemetry
    is STALE once the uptime has not moved for 0.6 s, then the driver faults (errors)."""
    clk, dev, tap, w = lockstep()
    w.start()
    w.write_command(WheelCommand(0.0, 0.05, 1))
    for k in range(1, 11):
        w.cycle_once(k * T)
    dev.inject(FaultKind.STUCK)
    statuses = []
    for k in range(11, 80):
        w.cycle_once(k * T)
        statuses.append(w.read_tach().status)
    first_stale = statuses.index(SampleStatus.STALE)
    assert 25 <= first_stale <= 40, first_stale            # 0.6 s plus up to one uptime LSB and a diag period
    assert w.fault == "errors" and w.fault_detail == "stale" and w.counters["stale_telemetry"] >= 5
    w.stop()


@pytest.mark.parametrize("how", ["drop", "lcl"])
def test_T6_014_a_silent_or_unpowered_wheel_is_fault_silent(how):
    clk, dev, tap, w = lockstep()
    w.start()
    w.write_command(WheelCommand(0.0, 0.05, 1))
    w.cycle_once(T)
    if how == "drop":
        dev.inject(FaultKind.DROP)
    else:
        out, pkt = w._transact("trip_lcl")
        assert out == "timeout" and pkt is None                 # TRIP-LCL executed: no reply (ICD §12.9.2)
        assert dev.lcl_tripped and dev.counters["no_reply"] == 1
    for k in range(2, 12):
        w.cycle_once(k * T)
    assert w.fault == "silent"
    if how == "lcl":
        assert dev.counters["unpowered"] > 0 and dev._drive_torque_nm() == 0.0
        dev.power_cycle()
        w.clear_fault()
        w.cycle_once(12 * T)
        assert w.fault is None and dev.mode == "current"
    w.stop()


def test_T6_015_stop_commands_zero_current_then_idle_and_is_idempotent():
    clk, dev, tap, w = lockstep()
    w.start()
    w.write_command(WheelCommand(0.0, 0.1, 1))
    w.cycle_once(T)
    n0 = len(tap.written)
    w.stop()
    w.stop()
    cmds = [t6.unpack_command(p.data)[:2] for p in wire(tap.written[n0:])]
    assert cmds == [("current", 0.0), ("idle", 0.0)] and dev.mode == "idle"


def test_T6_016_bus_budget_and_link_settings_at_460800():
    b = t6.bus_budget(460800)
    # APPLICATION-COMMAND 12 + 8, STANDARD 8 + 32, DIAGNOSTIC-GENERAL 8 + 27 bytes, framed
    assert (b["request_bytes"], b["reply_bytes"]) == (28, 67)
    assert b["poll_time_s"] == pytest.approx(95 * 10 / 460800) and b["max_poll_hz"] > 400
    assert t6.bus_budget(460800, with_diag=False)["total_bytes"] == 60
    assert profile.link_settings(460800) == {}
    slow = profile.link_settings(38400)
    assert slow["poll_hz"] < 50 and 2 * slow["reply_timeout_s"] < 1 / slow["poll_hz"]
    from rwdither.fsw.config import ConfigError
    with pytest.raises(ConfigError, match="^9600 baud is too slow for the NRWA-T6 poll"):
        profile.link_settings(9600)


def test_T6_017_params_default_to_460800_and_refuse_an_address_the_pins_cannot_set():
    from rwdither.fsw.config import ConfigError
    p = params()
    assert (p.baudrate, p.address, p.profile) == (460800, 0x01, "nrwa-t6")
    assert params(address=0x87).address == 0x87
    with pytest.raises(ConfigError, match=r"serial_wheel.address: 0x20 is no NRWA-T6 address"):
        params(address=0x20)


# ---------------------------------------------------------------------------------------------
# the emulator's dialect
# ---------------------------------------------------------------------------------------------
def test_SIM_T6_001_replies_echo_poll_and_b_none_without_poll_and_ranges_nack():
    dev = NrwaT6Device(None, WHEEL)
    d = t6.decoder()
    body = bytes((0x01, 0x11, 0x80 | 0x40 | 0x00))             # PING with B set
    (r,) = d.feed(dev.handle_bytes(b"\xc0" + sliplib.encode(body + crc16(body).to_bytes(2, "little")) + b"\xc0", 0.0))
    assert r.control == 0x80 | 0x40 | 0x20 and r.data == bytes((6, 1, 1, 0, 0)) and (r.src, r.dest) == (0x01, 0x11)
    assert dev.handle_bytes(t6.encode(0x01, "ping", poll=False), 0.0) == b"" and dev.counters["no_reply"] == 1
    assert dev.handle_bytes(t6.encode(0x02, "ping"), 0.0) == b""            # another wheel's address
    (r,) = d.feed(dev.handle_bytes(t6.encode(0x01, "peek", b"\x40"), 0.0))
    assert not r.ack                                                          # 0x31-0x9F reserved
    (r,) = d.feed(dev.handle_bytes(t6.encode(0x01, "application_telemetry", b"\x08"), 0.0))
    assert not r.ack
    for ident, size in t6.BLOCK_SIZES.items():
        (r,) = d.feed(dev.handle_bytes(t6.encode(0x01, "application_telemetry", bytes((ident,))), 0.0))
        assert r.ack and len(r.data) == size
    (r,) = d.feed(dev.handle_bytes(t6.encode(0x01, "application_command", t6.pack_command("speed", 10.0)), 0.0))
    assert r.ack and r.data == b"\x02" and dev.mode == "speed"
    dev.handle_bytes(b"\xc0\x01\x11\x80\x00\x00\xc0", 0.01)                  # a bad CRC latches fault bit 12
    (r,) = d.feed(dev.handle_bytes(t6.encode(0x01, "application_telemetry", b"\x00"), 0.02))
    assert t6.unpack_standard(r.data).faults & (1 << 12)


# ---------------------------------------------------------------------------------------------
# the bench through the profile
# ---------------------------------------------------------------------------------------------
def test_T6_020_bench_emulated_reversal_and_zero_crossing_replay(tmp_path, capsys):
    """``bench --emulated serial --wheel nrwa-t6``: a reversal with 0 faults, through zero in every
    case; a short HIL zero-crossing whose logs replay with 0 differences."""
    from rwdither.tools.cli import main
    assert main(["bench", "--emulated", "serial", "--wheel", "nrwa-t6", "--experiment", "reversal",
                 "--duration", "4", "--json", "--no-calibration", "--out", str(tmp_path / "rev")]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["faults"] == 0 and m["cycles"] > 0
    for name, c in m["cases"].items():
        assert c["faults"] == 0 and c["max_rate_rad_s"] > 0.0 > c["min_rate_rad_s"], (name, c)
    out = tmp_path / "zc"
    assert main(["bench", "--emulated", "serial", "--wheel", "nrwa-t6", "--experiment", "zero-crossing",
                 "--case", "offset_dither", "--duration", "8", "--json", "--no-calibration", "--out", str(out)]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["faults"] == 0 and m["cycles"] > 0
    logs = sorted(out.glob("bench_zero-crossing_*.log.csv"))
    assert logs
    for lp in logs:
        assert main(["replay", str(lp), "--diff", "--json", "--out", str(tmp_path / "r")]) == 0
        d = json.loads(capsys.readouterr().out)
        assert d["differences"] == 0 and d["cycles"] > 0, lp.name


def test_T6_021_bench_reversal_against_emulator_process(tmp_path):
    """``rwdither emulate --wheel nrwa-t6 --write-config`` (460800 baud by default) and ``rwdither bench``
    on the written config, two processes in real time: a reversal through zero, 0 faults, every
    telecommand answered."""
    cfg_path = tmp_path / "bench.yaml"
    proc, lines = start_emulator(cfg_path, "--wheel", "nrwa-t6")
    try:
        assert any(line.startswith("serial wheel (nrwa-t6, 460800 baud): /dev/") for line in lines), lines
        doc = yaml.safe_load(cfg_path.read_text())
        assert doc["serial_wheel"]["profile"] == "nrwa-t6" and doc["serial_wheel"]["baudrate"] == 460800
        doc.pop("torque_sensor", None)
        cfg_path.write_text(yaml.safe_dump(doc))
        r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg_path), "--experiment",
                            "reversal", "--duration", "2", "--json", "--out", str(tmp_path / "out")],
                           capture_output=True, text=True, cwd=REPO, timeout=120)
    finally:
        import signal
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads(r.stdout)
    assert m["faults"] == 0 and m["cycles"] > 0, m
    for name, c in m["cases"].items():
        assert c["faults"] == 0 and c["max_rate_rad_s"] > 0.0 > c["min_rate_rad_s"], (name, c)
    counters = [ln for ln in out.splitlines() if ln.startswith("wheel: ")]
    assert counters, out
    import ast
    c = ast.literal_eval(counters[-1][len("wheel: "):])
    assert c["requests"] > 0 and c["replies"] == c["requests"] and c["dropped"] == 0, c
    assert math.isfinite(m["cycles"])
