"""Modbus RTU torque sensor: frame layer, config and bus budget, and the driver against pymodbus's
server on a pty pair (spec: docs/torque_sensor.md section 5).

Requirements exercised:
  MBS-001 golden request and reply frames, CRC worked by hand, agree with pymodbus's own framer
  MBS-002 data types, word and byte orders: known vectors and a round trip
  MBS-003 every malformed reply is rejected under one named cause; >= 10^5 mutated replies, no exception
  MBS-004 the config is validated field by field; a poll rate the line cannot carry is refused
  MBS-005 on the pty: readings, CRC errors, short replies, exception replies, garbage, status bits counted
  MBS-006 a silent sensor is silent after stale_after_s (lockstep: exactly), then recovers
  MBS-007 a reply that is not the reply to its own poll (another function code, unit or byte count,
          or a reply to an earlier poll arriving late) is counted and never served
"""
from __future__ import annotations

import dataclasses
import math
import random
import struct
import time

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from rwdither.drivers.base import DriverError
from rwdither.drivers.modbus_sensor import (
    DATA_TYPES,
    RESPONSE_ERRORS,
    ModbusTorqueSensor,
    build_request,
    bus_budget,
    crc16_modbus,
    decode_response,
    load_params,
    raw_to_registers,
    registers_to_raw,
    with_crc,
)
from rwdither.fsw.clock import MonotonicClock, SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import SampleStatus, TorqueSensor
from rwdither.harness.sensors import MODBUS_EMULATED
from rwdither.sim.modbus_sensor_device import (
    STATUS_OVERRANGE,
    ModbusSensorDevice,
    ScriptedModbusLine,
    encode_registers,
    scripted_line,
)


def exception_reply(unit_id: int, function: str, code: int) -> bytes:
    return with_crc(bytes([unit_id, {"holding": 3, "input": 4}[function] | 0x80, code]))


def crc_bitwise(data: bytes) -> int:
    """CRC-16/MODBUS written out bit by bit (the reference the docstring below follows)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def pymodbus_crc_wire(body: bytes) -> bytes:
    """pymodbus's framer CRC, as the two bytes it puts on the wire."""
    from pymodbus.framer.rtu import FramerRTU
    return FramerRTU.compute_CRC(body).to_bytes(2, "big")


# ------------------------------------------------------------------------------- MBS-001 golden frames

def test_MBS_001_golden_request_crc_worked_by_hand():
    """Read one holding register (0x03) at address 0 of unit 1: body ``01 03 00 00 00 01``.

    CRC-16/MODBUS: register R = 0xFFFF; for each byte, R ^= byte, then 8 times: shift R right one
    bit, and if the bit shifted out was 1, R ^= 0xA001.

    byte 0x01: R = 0xFFFF ^ 0x01 = 0xFFFE
        out 0 -> 7FFF; out 1 -> 3FFF^A001 = 9FFE; out 0 -> 4FFF; out 1 -> 27FF^A001 = 87FE;
        out 0 -> 43FF; out 1 -> 21FF^A001 = 81FE; out 0 -> 40FF; out 1 -> 207F^A001 = 807E
    byte 0x03: R = 807E ^ 03 = 807D -> (E03F D01E 680F 9406 4A03 8500 4280 2140) = 0x2140
    byte 0x00: R = 2140 -> (10A0 0850 0428 0214 010A 0085 A043 F020) = 0xF020
    byte 0x00: R = F020 -> (7810 3C08 1E04 0F02 0781 A3C1 F1E1 D8F1) = 0xD8F1
    byte 0x00: R = D8F1 -> (CC79 C63D C31F C18E 60C7 9062 4831 8419) = 0x8419
    byte 0x01: R = 8419 ^ 01 = 8418 -> (420C 2106 1083 A840 5420 2A10 1508 0A84) = 0x0A84

    CRC = 0x0A84, sent low byte first: frame ``01 03 00 00 00 01 84 0A``.
    """
    body = bytes.fromhex("010300000001")
    assert crc_bitwise(body) == 0x0A84
    assert crc16_modbus(body) == 0x0A84
    assert crc16_modbus(b"123456789") == 0x4B37 == crc_bitwise(b"123456789")   # the catalogue check value
    frame = build_request(1, 0x03, 0, 1)
    assert frame == bytes.fromhex("01030000000184 0A".replace(" ", ""))
    assert frame[-2:] == pymodbus_crc_wire(body)


def test_MBS_001_request_and_reply_agree_with_pymodbus():
    """The emulated sensor's poll (unit 7, input registers 100..102) and its reply, by hand and by pymodbus.

    Request ``07 04 00 64 00 03`` -> CRC 0xB2F1 (register after each byte: 82FE 4302 C1C2 7A41
    30BA B2F1) -> ``07 04 00 64 00 03 F1 B2``. Reply with int32 12345 = 0x00003039 in registers
    100-101 (big word order) and status 0 in 102: ``07 04 06 00 00 30 39 00 00`` -> CRC 0x3E94
    (82FE 4302 C342 3143 F170 F0F0 5630 1456 3E94) -> ``... 94 3E``.
    """
    from pymodbus.framer.rtu import FramerRTU
    from pymodbus.pdu import DecodePDU
    from pymodbus.pdu.register_message import ReadInputRegistersRequest

    req = build_request(7, 0x04, 100, 3)
    assert req == bytes.fromhex("070400640003F1B2")
    from pymodbus.pdu.register_message import ReadHoldingRegistersRequest
    framer = FramerRTU(DecodePDU(False))
    pdu = ReadInputRegistersRequest(address=100, count=3, dev_id=7)
    assert framer.buildFrame(pdu) == req
    assert framer.buildFrame(ReadHoldingRegistersRequest(address=0, count=1, dev_id=1)) == build_request(1, 3, 0, 1)
    reply = bytes.fromhex("07040600003039000094 3E".replace(" ", ""))
    assert crc_bitwise(reply[:-2]) == 0x3E94 and reply == with_crc(reply[:-2])
    regs = decode_response(reply, 7, 0x04, 3)
    assert regs == [0x0000, 0x3039, 0x0000]
    assert registers_to_raw(regs[:2], "int32") == 12345.0
    used, decoded = framer.handleFrame(reply, 7, 0)
    assert used == len(reply) and list(decoded.registers) == regs
    exc = exception_reply(7, "input", 4)
    assert exc == bytes.fromhex("0784") + bytes([4]) + exc[-2:] and decode_response(exc, 7, 4, 3) == "exceptions"


def test_MBS_001_the_driver_sends_the_golden_request_on_the_pty(pty_rig):
    dev, drv, clock, src = pty_rig
    src.value = 0.012345
    step(dev, drv, clock)
    assert drv.last_request == bytes.fromhex("070400640003F1B2")
    assert drv.last_sample.torque_nm == pytest.approx(0.012345, abs=1e-12)
    assert drv.last_raw == 12345.0


# ------------------------------------------------------------------------------- MBS-002 data types

@pytest.mark.parametrize("value,dtype,word,byte,regs", [
    (1.0, "float32", "big", "big", [0x3F80, 0x0000]),          # ABCD
    (1.0, "float32", "little", "big", [0x0000, 0x3F80]),       # CDAB
    (1.0, "float32", "big", "little", [0x803F, 0x0000]),       # BADC
    (1.0, "float32", "little", "little", [0x0000, 0x803F]),    # DCBA
    (-2.0, "int16", "big", "big", [0xFFFE]),
    (-2.0, "int16", "big", "little", [0xFEFF]),
    (65535.0, "uint16", "big", "big", [0xFFFF]),
    (0x12345678, "int32", "big", "big", [0x1234, 0x5678]),
    (0x12345678, "int32", "little", "big", [0x5678, 0x1234]),
    (-1.0, "int32", "big", "big", [0xFFFF, 0xFFFF]),
])
def test_MBS_002_known_register_layouts(value, dtype, word, byte, regs):
    assert raw_to_registers(value, dtype, word, byte) == regs
    assert encode_registers(value, dtype, word, byte) == regs          # the device's own encoder
    assert registers_to_raw(regs, dtype, word, byte) == value


@settings(max_examples=300, deadline=None)
@given(dtype=st.sampled_from(sorted(DATA_TYPES)), word=st.sampled_from(["big", "little"]),
       byte=st.sampled_from(["big", "little"]), regs=st.lists(st.integers(0, 0xFFFF), min_size=2, max_size=2))
def test_MBS_002_any_register_image_round_trips(dtype, word, byte, regs):
    n = DATA_TYPES[dtype][0]
    regs = regs[:n]
    raw = registers_to_raw(regs, dtype, word, byte)
    if math.isnan(raw):
        return                                     # NaN payloads are not unique
    assert raw_to_registers(raw, dtype, word, byte) == regs
    assert encode_registers(raw, dtype, word, byte) == regs


# ------------------------------------------------------------------------------- MBS-003 rejection, fuzzing

GOLDEN = bytes.fromhex("070406000030390000943E")


def test_MBS_003_each_malformed_reply_has_one_named_cause():
    good = GOLDEN
    assert decode_response(good, 7, 4, 3) == [0, 0x3039, 0]
    assert decode_response(good[:-1], 7, 4, 3) == "short_frames"
    assert decode_response(b"", 7, 4, 3) == "short_frames"
    assert decode_response(good + b"\x00", 7, 4, 3) == "bad_length"
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x01
    assert decode_response(bytes(bad_crc), 7, 4, 3) == "crc_errors"
    assert decode_response(with_crc(b"\x08" + good[1:-2]), 7, 4, 3) == "unit_errors"
    assert decode_response(with_crc(b"\x07\x03" + good[2:-2]), 7, 4, 3) == "bad_function"
    assert decode_response(with_crc(b"\x07\x04\x05" + good[3:-2]), 7, 4, 3) == "bad_length"
    assert decode_response(exception_reply(7, "input", 2), 7, 4, 3) == "exceptions"


def test_MBS_003_fuzzed_replies_never_raise_and_every_bad_one_is_counted():
    """10^5 mutated replies (bit flips, byte replacement, insertion, deletion, truncation, random
    bytes) through decode_response and the value conversion: no exception; each input is either a
    valid reply (its CRC checked independently with pymodbus's framer) or counted under exactly one
    cause; a mutation that changes the frame is accepted only with a valid CRC over the new bytes."""
    from pymodbus.framer.rtu import FramerRTU
    rng = random.Random(11)
    counts = dict.fromkeys(RESPONSE_ERRORS, 0)
    counts["frames"] = 0
    n = 100_000
    accepted_changed = 0
    for i in range(n):
        f = bytearray(GOLDEN)
        op = i % 6
        if op == 0:
            for _ in range(rng.randint(1, 3)):
                j = rng.randrange(len(f))
                f[j] ^= 1 << rng.randrange(8)
        elif op == 1:
            f[rng.randrange(len(f))] = rng.randrange(256)
        elif op == 2:
            f.insert(rng.randrange(len(f) + 1), rng.randrange(256))
        elif op == 3:
            del f[rng.randrange(len(f))]
        elif op == 4:
            f = f[:rng.randrange(len(f))]
        else:
            f = bytearray(rng.randbytes(rng.randint(0, 20)))
        out = decode_response(bytes(f), 7, 4, 3)
        if isinstance(out, list):
            counts["frames"] += 1
            assert FramerRTU.check_CRC(bytes(f[:-2]), int.from_bytes(f[-2:], "big"))
            raw = registers_to_raw(out[:2], "int32")
            assert math.isfinite(1e-6 * raw)
            accepted_changed += bytes(f) != GOLDEN
        else:
            assert out in RESPONSE_ERRORS
            counts[out] += 1
    assert sum(counts.values()) == n
    assert counts["crc_errors"] > 10_000 and counts["short_frames"] > 10_000 and counts["bad_length"] > 10_000
    assert accepted_changed <= 10          # a CRC-16 lets through ~1 in 65536 random frames


# ------------------------------------------------------------------------------- MBS-004 config, budget

def test_MBS_004_defaults_field_errors_and_the_bus_budget():
    p = load_params({"port": "/dev/ttyUSB0"})
    assert (p.baudrate, p.parity, p.unit_id, p.function, p.data_type, p.poll_hz) == (
        115200, "N", 1, "holding", "float32", 100.0)
    # 8N1 at 115200: 10 bits a character; request 8 + reply 9 bytes; two 1.75 ms gaps; 2 ms turnaround
    b = bus_budget(p)
    assert b.char_bits == 10 and (b.request_bytes, b.response_bytes) == (8, 9)
    assert b.transaction_s == pytest.approx(17 * 10 / 115200 + 2 * 1.75e-3 + 2e-3)
    assert b.load == pytest.approx(b.transaction_s * 100)
    emu = load_params({"port": "x", **MODBUS_EMULATED})
    assert emu.read_span == (100, 3) and bus_budget(emu).response_bytes == 11
    for bad, key in [({"baudrate": 9}, "baudrate"), ({"parity": "M"}, "parity"), ({"unit_id": 0}, "unit_id"),
                     ({"unit_id": 248}, "unit_id"), ({"function": "coils"}, "function"),
                     ({"data_type": "int64"}, "data_type"), ({"word_order": "middle"}, "word_order"),
                     ({"scale": 0.0}, "scale"), ({"port": " "}, "port"), ({"register": 65535}, "register"),
                     ({"register": 10, "status_register": 11}, "status_register"),
                     ({"register": 10, "status_register": 40}, "status_register"),
                     ({"poll_hz": 150.0}, "poll_hz"), ({"baudrate": 9600}, "poll_hz"),
                     ({"timeout_s": 0.001}, "timeout_s"), ({"rate_hz": 5}, "rate_hz")]:
        with pytest.raises(ConfigError, match=rf"torque_sensor\.{key}"):
            load_params({"port": "x", **bad})
    # 9600 8E1 carries 100 Hz? no: 11 bits, 17 bytes = 19.5 ms + 2 x 4.0 ms gaps + 2 ms: 29.5 ms, <= 27 Hz
    slow = load_params({"port": "x", "baudrate": 9600, "parity": "E", "poll_hz": 20.0, "timeout_s": 0.1})
    assert bus_budget(slow).max_poll_hz == pytest.approx(0.8 / (17 * 11 / 9600 + 2 * 3.5 * 11 / 9600 + 0.002))
    assert 26 < bus_budget(slow).max_poll_hz < 28


_VALUES = {
    "port": st.one_of(st.text(max_size=8), st.integers()),
    "baudrate": st.one_of(st.integers(-10, 5_000_000), st.floats()),
    "parity": st.sampled_from(["N", "E", "O", "X", 1]),
    "stopbits": st.integers(0, 3),
    "unit_id": st.integers(-1, 300),
    "function": st.sampled_from(["holding", "input", "coil"]),
    "register": st.integers(-2, 70_000),
    "data_type": st.sampled_from(["int16", "uint16", "int32", "float32", "x"]),
    "word_order": st.sampled_from(["big", "little", "?"]),
    "byte_order": st.sampled_from(["big", "little", "?"]),
    "scale": st.floats(allow_nan=True, allow_infinity=True),
    "status_register": st.integers(-3, 70_000),
    "poll_hz": st.floats(-1, 2000),
    "timeout_s": st.floats(-1, 6),
    "stale_after_s": st.floats(-1, 70),
    "saturation_is_overrange": st.one_of(st.booleans(), st.integers(0, 1)),
}


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted(_VALUES) + ["bogus"]), st.none(), max_size=8).flatmap(
    lambda d: st.fixed_dictionaries({k: _VALUES.get(k, st.just(1)) for k in d})))
def test_MBS_004_loader_property_loads_or_names_a_field(data):
    """Any mapping either loads (and then the budget fits the poll rate and every field is in
    bounds) or raises ConfigError naming a torque_sensor field; nothing else escapes."""
    data = {"port": "p", **data}
    try:
        p = load_params(data)
    except ConfigError as e:
        assert str(e).startswith("torque_sensor")
        return
    assert p.port.strip() and 1 <= p.unit_id <= 247 and p.scale != 0.0
    assert bus_budget(p).transaction_s <= 0.8 / p.poll_hz and p.timeout_s >= bus_budget(p).transaction_s
    assert p.read_span[0] >= 0 and sum(p.read_span) <= 65536


# ------------------------------------------------------------------------------- on the pty

class Source:
    def __init__(self, value: float = 0.0) -> None:
        self.value = value

    def __call__(self) -> float:
        return self.value


@pytest.fixture
def pty_rig():
    src = Source(0.0)
    layout = load_params({"port": "x", **MODBUS_EMULATED})
    dev, path = ModbusSensorDevice.open_pty(src, layout, rate_hz=100.0)
    clock = SimClock(0.0)
    p = dataclasses.replace(layout, port=path, timeout_s=0.25, stale_after_s=0.05)
    drv = ModbusTorqueSensor(p, clock, threaded=False)
    drv.start()
    yield dev, drv, clock, src
    drv.stop()
    dev.close()


def step(dev, drv, clock, dt_s: float = 0.01):
    """One lockstep tick: the device samples, the driver polls once."""
    clock.advance(dt_s)
    dev.emit_once(clock.now_s())
    return drv.read_torque()


def test_MBS_005_readings_on_the_pty_follow_the_source(pty_rig):
    dev, drv, clock, src = pty_rig
    assert isinstance(drv, TorqueSensor)
    got = []
    for i in range(30):
        src.value = 0.001 * i - 0.01
        s = step(dev, drv, clock)
        assert s is not None and s.status == SampleStatus.OK and s.t_s == clock.now_s()
        got.append(s.torque_nm)
    assert got == pytest.approx([0.001 * i - 0.01 for i in range(30)], abs=5e-7)   # 1 uN-m per count
    assert drv.counters["frames"] == drv.counters["requests"] == 30 and drv.fault is None
    assert drv.read_torque() is None                      # no poll due before the next period


def test_MBS_005_line_faults_are_counted_under_their_cause(pty_rig):
    dev, drv, clock, src = pty_rig
    src.value = 0.02
    assert step(dev, drv, clock) is not None
    dev.corrupt_next_crc()
    assert step(dev, drv, clock) is None and drv.counters["crc_errors"] == 1
    dev.truncate_next()
    assert step(dev, drv, clock) is None and drv.counters["short_frames"] == 1
    dev.answer_exception(4)
    assert step(dev, drv, clock) is None and drv.counters["exceptions"] == 1
    dev.answer_exception(0)
    junk = dev.inject_garbage(7)
    time.sleep(0.05)                                      # the relay forwards it before the next poll
    s = step(dev, drv, clock)
    assert s is not None and s.torque_nm == pytest.approx(0.02)
    assert drv.counters["garbage_bytes"] == len(junk)
    src.value = 5.0                                       # beyond the device's 2 N-m full scale
    s = step(dev, drv, clock)
    assert s.status == SampleStatus.ERROR and drv.counters["status_errors"] == 1
    assert dev.counters["samples"] > 0 and STATUS_OVERRANGE == 1
    c = drv.counters
    assert c["requests"] == c["frames"] + c["crc_errors"] + c["short_frames"] + c["exceptions"] + c["no_response"]


def test_MBS_006_silent_sensor_lockstep_exact_then_recovers(pty_rig):
    """stale_after_s = 0.05 s at 100 Hz polls: silent at the 6th unanswered poll (0.06 s after the
    last reading), not at the 5th; one timeout counted per outage; the first reply ends it."""
    dev, drv, clock, src = pty_rig
    src.value = 0.01
    assert step(dev, drv, clock) is not None
    dev.go_silent()
    for k in range(1, 6):
        assert step(dev, drv, clock) is None
        assert drv.fault is None, k
    assert step(dev, drv, clock) is None and drv.fault == "silent"
    assert drv.counters["no_response"] == 6 and drv.counters["timeouts"] == 1
    for _ in range(3):
        step(dev, drv, clock)
    assert drv.counters["timeouts"] == 1
    dev.resume()
    assert step(dev, drv, clock) is not None and drv.fault is None and not drv.silent


def test_MBS_005_threaded_driver_in_real_time():
    src = Source(0.015)
    layout = load_params({"port": "x", **MODBUS_EMULATED})
    dev, path = ModbusSensorDevice.open_pty(src, layout, rate_hz=100.0)
    dev.start()
    drv = ModbusTorqueSensor(dataclasses.replace(layout, port=path, poll_hz=50.0, timeout_s=0.1),
                             MonotonicClock(), threaded=True)
    try:
        drv.start()
        deadline = time.monotonic() + 5.0
        while drv.counters["frames"] < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert drv.counters["frames"] >= 10
        s = drv.last_sample
        assert s.torque_nm == pytest.approx(0.015) and s.status == SampleStatus.OK
        assert drv.poll() == 0                               # the poller owns the line
    finally:
        drv.stop()
        dev.close()
    drv.stop()                                               # idempotent


def test_MBS_004_open_failure_is_a_driver_error():
    drv = ModbusTorqueSensor(load_params({"port": "/dev/does-not-exist-modbus"}), SimClock())
    with pytest.raises(DriverError, match="cannot open"):
        drv.start()
    assert drv.counters["serial_errors"] == 1
    assert drv.read_torque() is None and drv.poll() == 0
    drv.stop()


def test_MBS_002_float_register_layout_on_the_pty():
    """A float32 sensor with swapped words (CDAB), holding registers: what the device writes, the driver reads."""
    src = Source(-0.125)
    layout = load_params({"port": "x", "unit_id": 3, "function": "holding", "register": 0, "data_type": "float32",
                          "word_order": "little", "scale": 0.5})
    dev, path = ModbusSensorDevice.open_pty(src, layout)
    clock = SimClock(0.0)
    drv = ModbusTorqueSensor(dataclasses.replace(layout, port=path, timeout_s=0.5), clock, threaded=False)
    try:
        drv.start()
        s = step(dev, drv, clock)
        assert s.torque_nm == -0.125 and drv.last_raw == -0.25
        assert drv.last_request == build_request(3, 0x03, 0, 2)
        assert struct.pack(">f", -0.25)[2:] == bytes([0, 0])   # the low word first on the wire: 00 00 BE 80
    finally:
        drv.stop()
        dev.close()


@settings(max_examples=500, deadline=None)
@given(frame=st.binary(max_size=40), unit=st.integers(1, 247), fc=st.sampled_from([3, 4]), count=st.integers(1, 16))
def test_MBS_003_decoder_property_any_bytes(frame, unit, fc, count):
    """Any bytes: a list of ``count`` registers or one of the named causes; never an exception."""
    out = decode_response(frame, unit, fc, count)
    if isinstance(out, list):
        assert len(out) == count and all(0 <= r <= 0xFFFF for r in out)
    else:
        assert out in RESPONSE_ERRORS


@settings(max_examples=300, deadline=None)
@given(unit=st.integers(1, 247), fc=st.sampled_from([3, 4]), regs=st.lists(st.integers(0, 0xFFFF), min_size=1,
                                                                           max_size=16))
def test_MBS_003_decoder_property_valid_replies_decode_to_their_registers(unit, fc, regs):
    body = bytes([unit, fc, 2 * len(regs)]) + b"".join(r.to_bytes(2, "big") for r in regs)
    assert decode_response(with_crc(body), unit, fc, len(regs)) == regs
    assert decode_response(with_crc(body), unit % 247 + 1, fc, len(regs)) == "unit_errors"


# ------------------------------------------------------------------------------- MBS-007 stale, mismatched

SCRIPT_T_S = 0.05          # the scripted rig's timeout_s; poll k's reply carries k as its int32 value


class ScriptedSensor:
    """The driver (lockstep) on a ``ScriptedModbusLine``: unit 7, input registers 0-1, int32 = the
    poll's index, so a served reading names the poll whose reply it was. ``actions[k]`` says how
    the device answers poll k; a device still sending a late reply does not hear a request."""

    def __init__(self, actions):
        self.actions = list(actions)
        self.clock = SimClock(0.0)
        self.line = ScriptedModbusLine(self.clock, self.respond)
        self.busy_until_s = -1.0

    @staticmethod
    def reply(k, unit=7, fc=4, nbytes=4):
        data = struct.pack(">i", k) + bytes(max(0, nbytes - 4))
        return with_crc(bytes([unit, fc, nbytes]) + data[:nbytes])

    def respond(self, request, t_s):
        k = len(self.line.requests) - 1
        assert request == build_request(7, 4, 0, 2)
        if t_s < self.busy_until_s or k >= len(self.actions):
            return []
        kind, arg = self.actions[k]
        if kind == "good":
            return [(0.002, self.reply(k))]
        if kind == "fc":
            return [(0.002, self.reply(k, fc=arg))]
        if kind == "unit":
            return [(0.002, self.reply(k, unit=arg))]
        if kind == "nbytes":
            return [(0.002, self.reply(k, nbytes=arg))]
        if kind == "late":
            self.busy_until_s = t_s + arg * SCRIPT_T_S
            return [(arg * SCRIPT_T_S, self.reply(k))]
        if kind == "truncated":
            return [(0.002, self.reply(k)[:arg])]
        return []                                          # "none"

    def run(self):
        """Poll once per action; returns [(action, served sample or None)] and the driver."""
        out = []
        with scripted_line(self.line, self.clock) as url:
            p = load_params({"port": url, "unit_id": 7, "function": "input", "register": 0, "data_type": "int32",
                             "timeout_s": SCRIPT_T_S, "stale_after_s": 1.0})
            drv = ModbusTorqueSensor(p, self.clock, threaded=False)
            drv.start()
            try:
                for k, action in enumerate(self.actions):
                    while drv.counters["requests"] == k:
                        drv.poll()
                        if drv.counters["requests"] == k:
                            self.clock.advance(0.001)
                    # the served sample, taken without read_torque()'s own lockstep poll: that poll
                    # would send one more request whenever the last one has timed out (a late reply
                    # that kept the scripted clock past its timeout), one more than the actions
                    with drv._lock:
                        s, drv._latest = drv._latest, None
                    out.append((action, s))
            finally:
                drv.stop()
        return out, drv


def assert_no_stale(out):
    for k, (action, s) in enumerate(out):
        if s is not None:
            assert action[0] == "good" and s.torque_nm == k, (k, action, s)


@pytest.mark.parametrize("action, counter", [
    (("fc", 3), "bad_function"), (("fc", 0x10), "bad_function"), (("unit", 8), "unit_errors"),
    (("nbytes", 6), "bad_length"), (("nbytes", 2), "short_frames"), (("truncated", 8), "short_frames")])
def test_MBS_007_a_mismatched_reply_is_counted_never_served(action, counter):
    """A CRC-valid reply with another function code (0x03 to a 0x04 read), unit or byte count is
    the reply to some other request: counted under its cause, not a reading; the next poll reads."""
    out, drv = ScriptedSensor([("good", 0), action, ("good", 0)]).run()
    assert_no_stale(out)
    assert [s is not None for _, s in out] == [True, False, True]
    assert drv.counters[counter] == 1 and drv.counters["frames"] == 2


@pytest.mark.parametrize("late", [1.05, 1.3, 1.5, 1.7, 1.95])
def test_MBS_007_a_late_reply_is_not_the_next_polls_reading(late):
    """Poll 1's reply comes ``late`` x timeout_s after its request, the busy device missing poll
    2's request: the late reply is discarded (late_replies), never served as poll 2's reading."""
    out, drv = ScriptedSensor([("good", 0), ("late", late), ("good", 0), ("good", 0)]).run()
    assert_no_stale(out)
    assert out[1][1] is None and out[2][1] is not None and out[2][1].torque_nm == 2
    assert drv.counters["late_replies"] == 1 and drv.counters["no_response"] == 1


_ACTIONS = st.one_of(
    st.tuples(st.just("good"), st.just(0)), st.tuples(st.just("none"), st.just(0)),
    st.tuples(st.just("fc"), st.sampled_from([1, 2, 3, 5, 0x10, 0x17, 0x43, 0x84])),
    st.tuples(st.just("unit"), st.sampled_from([0, 6, 8, 247])),
    st.tuples(st.just("nbytes"), st.sampled_from([0, 2, 3, 5, 6, 8])),
    # late: from 1.05 timeout_s on; nearer the timeout the reply lands within the poll's own last 1-ms
    # step of the scripted clock and is served as that poll's own reading (its value k: not stale)
    st.tuples(st.just("late"), st.floats(1.05, 1.99)), st.tuples(st.just("truncated"), st.integers(0, 8)))


@settings(max_examples=150, deadline=None)
@given(st.lists(_ACTIONS, min_size=1, max_size=12))
@example([("good", 0), ("late", 1.75), ("late", 1.99)])     # the rig's read once polled a 4th time here
def test_MBS_007_property_any_sequence_of_replies_serves_only_own_replies(actions):
    """Any sequence of good, missing, mismatched, late and truncated replies: nothing escapes, a
    reading is served only from the good reply to its own poll, and every good reply to a poll the
    device heard is served."""
    rig = ScriptedSensor(actions)
    out, drv = rig.run()
    assert_no_stale(out)
    assert drv.counters["requests"] == len(actions)
    for k, (action, s) in enumerate(out):
        if action[0] == "good":
            assert s is not None and s.torque_nm == k


def test_MBS_007_wrong_function_and_late_reply_on_the_pty(pty_rig):
    """The pymodbus server behind the faultable line (the emulated layout reads input registers,
    0x04): a reply turned into 0x03 is refused; a reply delayed 1.5 x timeout_s (the busy device
    missing the next request) is not the next poll's reading."""
    dev, drv, clock, src = pty_rig
    src.value = 0.01
    assert step(dev, drv, clock).torque_nm == pytest.approx(0.01)
    dev.wrong_function_next()
    src.value = 0.02
    assert step(dev, drv, clock) is None and drv.counters["bad_function"] == 1
    assert dev.counters["wrong_function"] == 1
    src.value = 0.03
    assert step(dev, drv, clock).torque_nm == pytest.approx(0.03)
    dev.delay_next(1.5 * drv.params.timeout_s)
    src.value = 0.04                                     # the late reply carries 0.04
    assert step(dev, drv, clock) is None and drv.counters["no_response"] == 1
    src.value = 0.05
    s = step(dev, drv, clock)
    assert s is not None and s.torque_nm == pytest.approx(0.05)
    assert drv.counters["late_replies"] == 1 and dev.counters["delayed"] == 1
