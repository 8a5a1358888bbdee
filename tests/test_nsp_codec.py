"""NSP codec: CRC, SLIP framing, control byte, streaming decoder, protocol table (drivers/nsp.py)."""
from __future__ import annotations

import math
import random
import time

import pytest
from rwdither.drivers.nsp import (
    ACK_BIT,
    END,
    ESC,
    ESC_END,
    ESC_ESC,
    POLL_BIT,
    NspDecoder,
    NspTable,
    Packet,
    crc16,
    encode_packet,
    packet_body,
)
from rwdither.fsw.config import ConfigError, load_yaml_text

TABLE = NspTable.load()


def textbook_crc(data: bytes) -> int:
    """Independent oracle: bitwise reflected CRC-16, poly 0x1021 (reflected 0x8408), init 0xFFFF."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


# ---------------------------------------------------------------------------------------------
# CRC (NSP-002)
# ---------------------------------------------------------------------------------------------

def test_NSP_002_crc_check_value():
    assert crc16(b"123456789") == 0x6F91
    assert crc16(b"") == 0xFFFF          # init, no final XOR


def test_NSP_002_crc_matches_textbook_algorithm_on_random_data():
    rng = random.Random(2)
    for _ in range(300):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        assert crc16(data) == textbook_crc(data)


def test_NSP_002_trailing_zero_after_crc_passes_and_payload_length_checks_catch_it():
    """A property of any CRC without final XOR: crc(M + crc_le(M)) == 0, so one 0x00 appended after
    the CRC still checks (crc(M + c_lo) == c_hi). The frame decodes with one extra data byte; the
    payload length checks of the table (telemetry block, write_mode) are what reject it."""
    body = packet_body(0x11, 0x20, TABLE.command("read_telemetry"), False, True,
                       TABLE.pack_telemetry({"mode": 4, "count": 1}))
    assert crc16(body) == 0
    import sliplib
    (p,) = NspDecoder().feed(bytes([END]) + sliplib.encode(body + b"\x00") + bytes([END]))
    assert len(p.data) == TABLE.telemetry_bytes + 1
    with pytest.raises(ValueError):
        TABLE.unpack_telemetry(p.data)


# ---------------------------------------------------------------------------------------------
# Golden packets, worked out byte by byte (NSP-001..004)
# ---------------------------------------------------------------------------------------------

def test_NSP_001_golden_ping_request():
    # dest 0x20 (wheel), src 0x11 (host), control 0x80 = poll | PING(0x00); CRC(20 11 80) = 0x3249 -> 49 32
    wire = bytes([0xC0, 0x20, 0x11, 0x80, 0x49, 0x32, 0xC0])
    assert encode_packet(0x20, 0x11, TABLE.command("ping"), poll=True, ack=False) == wire
    assert NspDecoder().feed(wire) == [Packet(0x20, 0x11, 0x00, True, False, b"")]


def test_NSP_001_golden_read_telemetry_request():
    # control 0x87 = poll | READ_TELEMETRY(0x07); CRC(20 11 87) = 0x46F6 -> F6 46
    wire = bytes([0xC0, 0x20, 0x11, 0x87, 0xF6, 0x46, 0xC0])
    assert encode_packet(0x20, 0x11, TABLE.command("read_telemetry")) == wire


def test_NSP_001_golden_write_mode_with_both_escapes_in_data():
    # write_mode torque, setpoint raw 0x0000DBC0 = 56256 uN-m (little-endian C0 DB 00 00):
    # body 20 11 88 | 04 C0 DB 00 00, CRC = 0x74FA -> FA 74; C0 -> DB DC, DB -> DB DD.
    data = TABLE.pack_mode("torque", 0.056256)
    assert data == bytes([0x04, 0xC0, 0xDB, 0x00, 0x00])
    wire = bytes([0xC0, 0x20, 0x11, 0x88, 0x04, 0xDB, 0xDC, 0xDB, 0xDD, 0x00, 0x00, 0xFA, 0x74, 0xC0])
    assert encode_packet(0x20, 0x11, TABLE.command("write_mode"), data=data) == wire
    (pkt,) = NspDecoder().feed(wire)
    assert pkt.data == data
    assert TABLE.unpack_mode(pkt.data) == ("torque", pytest.approx(0.056256, abs=1e-12))


def test_NSP_001_golden_write_mode_with_escape_in_crc():
    # setpoint 106 uN-m (6A 00 00 00): CRC(20 11 88 04 6A 00 00 00) = 0xACC0 -> C0 AC; C0 escaped.
    data = TABLE.pack_mode("torque", 106e-6)
    wire = bytes([0xC0, 0x20, 0x11, 0x88, 0x04, 0x6A, 0x00, 0x00, 0x00, 0xDB, 0xDC, 0xAC, 0xC0])
    assert encode_packet(0x20, 0x11, 0x08, data=data) == wire
    assert NspDecoder().feed(wire)[0].data == data


def test_NSP_003_golden_nack_and_ack_replies():
    # NACK of write_mode: control 0x08 (no poll, B/ACK clear); CRC(11 20 08) = 0x4901
    nack = bytes([0xC0, 0x11, 0x20, 0x08, 0x01, 0x49, 0xC0])
    assert encode_packet(0x11, 0x20, 0x08, poll=False, ack=False) == nack
    (p,) = NspDecoder().feed(nack)
    assert (p.poll, p.ack, p.command, p.control) == (False, False, 0x08, 0x08)
    # ACK of PING: control 0x40; CRC(11 20 40) = 0x874D
    ack = bytes([0xC0, 0x11, 0x20, 0x40, 0x4D, 0x87, 0xC0])
    assert encode_packet(0x11, 0x20, 0x00, poll=False, ack=True) == ack
    (p,) = NspDecoder().feed(ack)
    assert p.ack and not p.poll and p.control == ACK_BIT


def test_NSP_003_control_byte_bits_and_ranges():
    body = packet_body(1, 2, 0x1F, poll=True, ack=True)
    assert body[2] == POLL_BIT | ACK_BIT | 0x1F
    with pytest.raises(ValueError):
        packet_body(1, 2, 0x20, True, False)         # command is 5 bits
    with pytest.raises(ValueError):
        packet_body(256, 2, 0, True, False)


# ---------------------------------------------------------------------------------------------
# SLIP escape cases (NSP-001)
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("payload, escaped", [
    (bytes([END]), bytes([ESC, ESC_END])),
    (bytes([ESC]), bytes([ESC, ESC_ESC])),
    (bytes([END, END]), bytes([ESC, ESC_END, ESC, ESC_END])),
    (bytes([ESC, END]), bytes([ESC, ESC_ESC, ESC, ESC_END])),
    (bytes([END, ESC]), bytes([ESC, ESC_END, ESC, ESC_ESC])),
    (bytes([ESC_END, ESC_ESC]), bytes([ESC_END, ESC_ESC])),      # DC/DD alone are literal
    (bytes([ESC, ESC_END]), bytes([ESC, ESC_ESC, ESC_END])),     # an ESC followed by a literal DC
])
def test_NSP_001_slip_escape_cases(payload, escaped):
    wire = encode_packet(0x20, 0x11, 0x08, data=payload)
    body = packet_body(0x20, 0x11, 0x08, True, False, payload)
    assert wire[0] == END and wire[-1] == END
    assert END not in wire[1:-1]
    assert escaped in wire
    assert NspDecoder().feed(wire)[0].data == payload
    # and the whole body round-trips, including escapes that the CRC bytes may need
    assert len(wire) == 2 + len(body) + sum(b in (END, ESC) for b in body)


def test_NSP_005_bad_escape_sequences_are_slip_errors():
    d = NspDecoder()
    good = encode_packet(0x20, 0x11, 0x07)
    # ESC followed by a byte other than DC/DD, and a trailing ESC before END
    assert d.feed(bytes([END, 0x20, ESC, 0x41, 0x11, 0x87, 0x01, END])) == []
    assert d.feed(bytes([0x20, 0x11, 0x87, 0x01, ESC, END])) == []
    assert d.counters["slip_errors"] == 2
    assert d.feed(good) == [Packet(0x20, 0x11, 0x07, True, False)]
    assert d.counters["frames"] == 1


# ---------------------------------------------------------------------------------------------
# Streaming decoder (NSP-005)
# ---------------------------------------------------------------------------------------------

def test_NSP_005_split_across_feeds_byte_by_byte():
    wire = encode_packet(0x20, 0x11, 0x08, data=bytes([4, 0xC0, 0xDB, 0, 0]))
    d = NspDecoder()
    got = []
    for b in wire * 3:
        got += d.feed(bytes([b]))
    assert len(got) == 3 and d.counters["frames"] == 3
    assert d.bad_frames == 0 and d.counters["garbage_bytes"] == 0


def test_NSP_005_back_to_back_frames_share_an_end_and_fill_ends_ignored():
    a = encode_packet(0x20, 0x11, 0x00)
    b = encode_packet(0x20, 0x11, 0x07)
    shared = a + b[1:]                      # one END between frames
    d = NspDecoder()
    assert [p.command for p in d.feed(shared + bytes([END]) * 5 + a)] == [0, 7, 0]
    assert d.bad_frames == 0


def test_NSP_005_resynchronizes_on_next_end_after_garbage():
    good = encode_packet(0x20, 0x11, 0x07)
    d = NspDecoder()
    # start mid-frame: 4 bytes before the first END are a lost frame's tail
    out = d.feed(b"\x01\x02\x03\x04" + good)
    assert len(out) == 1 and d.counters["garbage_bytes"] == 4 and d.bad_frames == 0
    # garbage between frames is one bad frame, then the next frame decodes
    out = d.feed(b"noise-without-end" + good)
    assert len(out) == 1
    assert d.counters["crc_errors"] + d.counters["short_frames"] + d.counters["slip_errors"] == 1
    # a corrupted frame is counted, the next one is fine
    bad = bytearray(good)
    bad[2] ^= 0x01
    out = d.feed(bytes(bad) + good)
    assert len(out) == 1 and d.counters["crc_errors"] >= 1


def test_NSP_005_short_and_oversize_frames():
    d = NspDecoder(max_frame_bytes=64)
    d.feed(bytes([END]))
    assert d.feed(bytes([0x20, 0x11, 0x87, 0xF6, END])) == []    # 4 bytes < 5
    assert d.counters["short_frames"] == 1
    assert d.feed(bytes(200)) == []                              # no END within 64 bytes
    assert d.counters["oversize_frames"] == 1
    assert d.counters["garbage_bytes"] >= 200
    # after an oversize frame, the decoder waits for an END, then decodes normally
    good = encode_packet(0x20, 0x11, 0x07)
    assert d.feed(bytes(10) + good) == [Packet(0x20, 0x11, 0x07, True, False)]


def test_NSP_005_fuzz_random_and_mutated_streams_never_raise_and_count_every_bad_frame():
    """>= 10^5 random and mutated byte strings; every candidate frame is a frame or a counted error."""
    rng = random.Random(1993)
    d = NspDecoder()
    d.feed(bytes([END]))                                  # synchronized from here on
    valid = [encode_packet(rng.randrange(256), rng.randrange(256), rng.randrange(32), rng.random() < .5,
                           rng.random() < .5, bytes(rng.randrange(256) for _ in range(rng.randrange(12))))
             for _ in range(64)]
    n_cases = 100_000
    candidates = 0
    accepted_mutants = 0
    single_byte_mutants_accepted = 0
    t0 = time.perf_counter()
    for i in range(n_cases):
        kind = i % 4
        if kind == 0:       # random bytes, any length, may contain ENDs
            s = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 24)))
            pkts = d.feed(s + bytes([END]))
            continue
        original = rng.choice(valid)[1:-1]                  # escaped content, no END inside
        base = bytearray(original)
        if kind == 1:       # one byte substituted by a non-END, non-ESC byte (a line error)
            j = rng.randrange(len(base))
            orig = base[j]
            base[j] = rng.choice([b for b in range(256) if b not in (END, ESC, orig)])
            if orig in (ESC, ESC_END, ESC_ESC) or (j > 0 and base[j - 1] == ESC):
                single = False  # the change also altered an escape; the decoded length may change
            else:
                single = True
        elif kind == 2:     # truncated
            base = base[:rng.randrange(len(base))]
            single = False
        else:               # random insertions/deletions
            for _ in range(rng.randrange(1, 4)):
                j = rng.randrange(len(base) + 1)
                if rng.random() < 0.5 and base:
                    del base[min(j, len(base) - 1)]
                else:
                    base.insert(j, rng.choice([b for b in range(256) if b != END]))
            single = False
        if bytes(base) == original:
            base = base[:-1]                                  # a mutation that undid itself
            single = False
        before_good = d.counters["frames"]
        before_bad = d.bad_frames
        pkts = d.feed(bytes(base) + bytes([END]))
        if base:
            candidates += 1
            # exactly one outcome per candidate frame
            assert (d.counters["frames"] - before_good) + (d.bad_frames - before_bad) == 1
        else:
            assert not pkts
        m = bytes(base)
        zero_tail = m == original + b"\x00" or original == m + b"\x00"   # see test_NSP_002_trailing_zero...
        if pkts and not zero_tail:
            accepted_mutants += 1
            if single:
                single_byte_mutants_accepted += 1
    elapsed = time.perf_counter() - t0
    assert d.counters["internal_errors"] == 0
    assert single_byte_mutants_accepted == 0          # CRC-16 detects every single-byte error
    # A length-changing mutation passes the CRC with probability ~2^-16.
    assert accepted_mutants <= 10, accepted_mutants
    assert candidates > 70_000
    assert elapsed < 10.0


def test_NSP_005_decoder_survives_non_bytes_input_by_counting():
    d = NspDecoder()
    assert d.feed(None) == []        # type: ignore[arg-type]
    assert d.counters["internal_errors"] == 1
    assert d.feed(encode_packet(1, 2, 3) * 2)[0].command == 3


# ---------------------------------------------------------------------------------------------
# Table (configs/nsp.yaml)
# ---------------------------------------------------------------------------------------------

def test_NSP_004_table_loads_and_has_the_required_codes():
    t = TABLE
    for name in ("ping", "init", "read_telemetry", "write_mode", "read_errors", "clear_errors"):
        assert 0 <= t.command(name) <= 0x1F
    assert t.mode("idle") != t.mode("torque")
    assert t.telemetry_bytes == 10 and t.mode_payload_bytes == 5


def test_NSP_004_telemetry_and_setpoint_round_trip_little_endian():
    t = TABLE
    blk = t.pack_telemetry({"mode": 4, "errors": 5, "speed": -3.0, "current": 1.234, "count": 65535})
    assert blk[2:6] == int(round(-3.0 / t.telemetry_fields[2].si_per_lsb)).to_bytes(4, "little", signed=True)
    v = t.unpack_telemetry(blk)
    assert v["mode"] == 4 and v["errors"] == 5 and v["count"] == 65535
    assert v["speed"] == pytest.approx(-3.0, abs=t.telemetry_fields[2].si_per_lsb / 2)
    assert v["current"] == pytest.approx(1.234, abs=0.0005)
    with pytest.raises(ValueError):
        t.unpack_telemetry(blk[:-1])
    # saturation at the wire type's range, and the post-rounding limit
    assert t.unpack_mode(t.pack_mode("torque", 1e9))[1] == pytest.approx(0x7FFFFFFF * 1e-6)
    assert t.unpack_mode(t.pack_mode("torque", 0.2000004, limit_si=0.2))[1] <= 0.2
    assert t.unpack_mode(t.pack_mode("torque", float("nan"), limit_si=0.2))[1] == 0.0


def _table_text() -> dict:
    from importlib import resources
    return load_yaml_text(resources.files("rwdither.configs").joinpath("nsp.yaml").read_text())


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d["commands"].update(ping=0x20), "nsp.commands.ping"),
    (lambda d: d["commands"].pop("init"), "nsp.commands.init: missing"),
    (lambda d: d["commands"].update(init=0x07), "already used"),
    (lambda d: d["setpoint"].update(torque_nm_per_lsb=0), "nsp.setpoint.torque_nm_per_lsb"),
    (lambda d: d["setpoint"].update(type="i64"), "nsp.setpoint.type"),
    (lambda d: d["telemetry"]["fields"].pop(2), "missing required field 'speed'"),
    (lambda d: d["telemetry"]["fields"][0].update(type="u9"), "nsp.telemetry.fields[0].type"),
    (lambda d: d["addresses"].update(wheel=0x11), "nsp.addresses.wheel"),
    (lambda d: d.update(extra={}), "nsp.extra: unknown section"),
])
def test_NSP_004_invalid_table_is_refused_naming_the_field(mutate, needle):
    d = _table_text()
    mutate(d)
    with pytest.raises(ConfigError, match=None) as e:
        NspTable.from_mapping(d)
    assert needle in str(e.value)


def test_NSP_005_frame_limit_does_not_depend_on_read_chunking():
    """A frame over ``max_frame_bytes`` (escaped) is dropped whether it arrives in one read or in 64-byte
    reads, with the same counters; a 100 kB frame in one read is not decoded past a 512-byte limit."""
    big = encode_packet(0x11, 0x22, 3, data=b"\xc0" * 298)       # 298 ENDs escape to 596 bytes + header
    assert len(big) > 512
    good = encode_packet(0x11, 0x22, 3, data=b"ok")
    stream = good + big + good
    one, parts = NspDecoder(512), NspDecoder(512)
    a = one.feed(stream)
    b = [p for k in range(0, len(stream), 64) for p in parts.feed(stream[k:k + 64])]
    assert a == b and [p.data for p in a] == [b"ok", b"ok"]
    assert one.counters == parts.counters and one.counters["oversize_frames"] == 1
    huge = NspDecoder(512)
    got = huge.feed(good + encode_packet(1, 2, 3, data=bytes(100_000)) + good)
    assert [p.data for p in got] == [b"ok", b"ok"]
    assert huge.counters["oversize_frames"] == 1


# ---------------------------------------------------------------------------------------------
# NSP-006 scaling bounds: no LSB that overflows the conversion or loses the value
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("where, value, needle", [
    ("setpoint.torque_nm_per_lsb", 1e-320, "nsp.setpoint.torque_nm_per_lsb: must be >= 1e-12"),
    ("setpoint.torque_nm_per_lsb", 5e-324, "nsp.setpoint.torque_nm_per_lsb: must be >= 1e-12"),
    ("setpoint.torque_nm_per_lsb", 1e-30, "nsp.setpoint.torque_nm_per_lsb: must be >= 1e-12"),
    ("setpoint.torque_nm_per_lsb", 1e300, "nsp.setpoint.torque_nm_per_lsb: must be <= 1"),
    ("setpoint.torque_nm_per_lsb", float("inf"), "nsp.setpoint.torque_nm_per_lsb: must be finite"),
    ("setpoint.speed_rad_s_per_lsb", 1e-320, "nsp.setpoint.speed_rad_s_per_lsb: must be >= 1e-09"),
    ("fields.2.si_per_lsb", 1e-320, "nsp.telemetry.fields[2].si_per_lsb: must be >= 1e-12"),
    ("fields.2.si_per_lsb", 1e300, "nsp.telemetry.fields[2].si_per_lsb: must be <= 1e+06"),
    ("kt", 1e300, "nsp.telemetry.torque_per_amp_nm_a: must be <= 100"),
])
def test_NSP_006_lsb_that_overflows_or_loses_the_value_is_refused(where, value, needle):
    d = _table_text()
    if where.startswith("setpoint."):
        d["setpoint"][where.split(".")[1]] = value
    elif where.startswith("fields."):
        d["telemetry"]["fields"][2]["si_per_lsb"] = value
    else:
        d["telemetry"]["torque_per_amp_nm_a"] = value
    with pytest.raises(ConfigError) as e:
        NspTable.from_mapping(d)
    assert str(e.value).startswith(needle) and "(range [" in str(e.value)


def test_NSP_006_pack_mode_never_raises_and_never_exceeds_the_limit():
    t = TABLE
    top = t.setpoint_range_si("torque")
    assert top == pytest.approx(0x7FFFFFFF * 1e-6)
    specials = [0.0, -0.0, 1e-320, 0.05, -0.3, 1e300, -1e300, float("inf"), float("-inf"), float("nan")]
    for sp in specials:
        for lim in [None, 0.0, 0.2, 1e300, float("inf"), float("nan"), 5e-324]:
            mode, v = t.unpack_mode(t.pack_mode("torque", sp, lim))
            assert mode == "torque" and math.isfinite(v) and -top - 1e-6 <= v <= top     # i32: -2^31 .. 2^31-1
            if lim is not None and math.isfinite(lim):
                assert abs(v) <= lim


def test_NSP_006_f32_fields_saturate_instead_of_overflowing():
    d = _table_text()
    d["telemetry"]["fields"][3].update(type="f32", si_per_lsb=1.0)
    d["setpoint"]["type"] = "f32"
    t = NspTable.from_mapping(d)
    v = t.unpack_telemetry(t.pack_telemetry({"current": 1e300, "speed": 1.0}))
    assert v["current"] == pytest.approx(3.4028234663852886e38)
    assert t.unpack_mode(t.pack_mode("torque", -1e300))[1] == pytest.approx(-3.4028234663852886e38 * 1e-6)


def test_NSP_006_wheel_refuses_a_torque_limit_the_setpoint_cannot_carry():
    from rwdither.drivers.nsp_wheel import SerialWheelParams, check_torque_scaling
    ok = SerialWheelParams.from_mapping({"port": "loop://", "torque_limit_nm": 0.5})
    check_torque_scaling(ok, TABLE)
    d = _table_text()
    d["setpoint"].update(type="i16", torque_nm_per_lsb=1e-6)          # i16 x 1 uN-m: +/- 32.8 mN-m
    small = NspTable.from_mapping(d)
    with pytest.raises(ConfigError, match=r"^serial_wheel.torque_limit_nm: 0.5 N-m must be within "
                                          r"\[1e-06, 0.032767\] N-m"):
        check_torque_scaling(ok, small)
    d = _table_text()
    d["setpoint"]["torque_nm_per_lsb"] = 1.0                           # one LSB above the limit
    with pytest.raises(ConfigError, match=r"at least one torque LSB"):
        check_torque_scaling(ok, NspTable.from_mapping(d))
    with pytest.raises(ConfigError, match=r"serial_wheel.torque_limit_nm: must be <= 100"):
        SerialWheelParams.from_mapping({"port": "loop://", "torque_limit_nm": 1e300})
