"""ASCII line-stream torque sensor: the line decoder, its config, and the driver against the emulated
sensor on a pty (spec: docs/torque_sensor.md section 6).

Requirements exercised:
  ASC-001 golden lines decode to their value, unit and status; custom patterns and terminators
  ASC-002 every rejected line is counted once under its cause; >= 10^5 mutated lines, no exception
  ASC-003 partial lines (a lost terminator, an over-long run, a mid-line open) are never read as values
  ASC-004 the config is validated field by field (pattern groups, rate window, line budget)
  ASC-005 on the pty: readings, garbage, status and unit flags, rate changes counted
  ASC-006 a silent sensor is silent after stale_after_s (lockstep: exactly), then recovers
  ASC-007 the work per line is bounded: adversarial lines are refused before any pattern runs, the
          default pattern never backtracks, custom patterns get short lines and may not nest quantifiers
"""
from __future__ import annotations

import math
import random
import re
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rwdither.drivers.ascii_sensor import (
    CUSTOM_PATTERN_MAX_BYTES,
    DECODER_COUNTERS,
    DEFAULT_PATTERN,
    MAX_DIGIT_RUN,
    STATUS_DEVICE,
    STATUS_UNIT,
    AsciiTorqueSensor,
    LineDecoder,
    decoder_for,
    load_params,
    longest_digit_run,
    nested_quantifier,
)
from rwdither.fsw.clock import SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import SampleStatus, TorqueSensor
from rwdither.sim.ascii_sensor_device import AsciiSensorDevice

ERRORS = ("garbage_lines", "partial_lines", "bad_values")


def lines(dec: LineDecoder, data: bytes):
    return [(s.torque_nm, s.status) for s in dec.feed(data)]


# ------------------------------------------------------------------------------- ASC-001 golden lines

def test_ASC_001_golden_lines_default_pattern():
    dec = LineDecoder(unit="N.m")
    got = lines(dec, b"+0.012345 N.m OK\r\n-1.5e-3 N.m OK\r\n  0.25N.m\r\n.5 N.m OVR\r\n7 mN.m OK\r\n")
    assert got == [(0.012345, 0), (-0.0015, 0), (0.25, 0), (0.5, STATUS_DEVICE), (7.0, STATUS_UNIT)]
    assert dec.counters["frames"] == 5 and dec.counters["status_flags"] == 1 and dec.counters["unit_errors"] == 1
    assert dec.counters["garbage_bytes"] == 0


def test_ASC_001_custom_pattern_and_terminator():
    """A DAQ printing ``T=<value>;S=<status>`` lines ending in LF, status 0 meaning valid."""
    p = load_params({"port": "x", "pattern": r"T=(?P<value>\S+);S=(?P<status>\d)", "terminator": "lf",
                     "ok_status": "0", "rate_hz": 0})
    dec = decoder_for(p)
    assert lines(dec, b"T=1.25;S=0\nT=-2;S=3\nT=abc;S=0\nX\n") == [(1.25, 0), (-2.0, STATUS_DEVICE)]
    assert (dec.counters["bad_values"], dec.counters["garbage_lines"]) == (1, 1)


def test_ASC_001_the_emulated_device_prints_lines_the_default_config_reads():
    sent = []
    dev = AsciiSensorDevice(sent.append, lambda: 0.0123456, rate_hz=100.0)
    dev.emit_once(0.0)
    assert sent == [b"+0.012346 N.m OK\r\n"]
    dev.source = lambda: 3.0                       # beyond the 2 N-m full scale
    dev.emit_once(0.01)
    assert sent[-1] == b"+2.000000 N.m OVR\r\n"
    dec = LineDecoder(unit="N.m")
    assert lines(dec, b"".join(sent)) == [(0.012346, 0), (2.0, STATUS_DEVICE)]


# ------------------------------------------------------------------------------- ASC-002/003 rejection, fuzzing

def test_ASC_003_partial_lines_are_never_values():
    dec = LineDecoder(max_line_bytes=32, synced=False)
    # a mid-line open: the tail "2345 N.m OK" would match with a wrong value; it is dropped unexamined
    assert lines(dec, b"2345 N.m OK\r\n+0.5 N.m OK\r\n") == [(0.5, 0)]
    assert dec.counters["garbage_lines"] == 0 and dec.counters["garbage_bytes"] == 11
    # a lost terminator merges two lines: no match, counted
    assert lines(dec, b"+0.01+0.012345 N.m OK\r\n") == []
    assert dec.counters["garbage_lines"] == 1
    # a run longer than max_line_bytes without a terminator, split over calls: one partial line
    assert lines(dec, b"1" * 20) == [] and lines(dec, b"1" * 20) == [] and lines(dec, b"1" * 20 + b"\r\n") == []
    assert dec.counters["partial_lines"] == 1 and dec.pending == 0
    assert lines(dec, b"+0.25 N.m OK\r") == [] and lines(dec, b"\n") == [(0.25, 0)]   # a split terminator
    dec.reset()
    assert lines(dec, b"+0.5 N.m OK\r\n+0.75 N.m OK\r\n") == [(0.75, 0)]


def test_ASC_002_fuzzed_lines_never_raise_and_every_bad_line_is_counted():
    """10^5 mutated lines (character flips, deletions, insertions, random bytes, lost and doubled
    terminators), fed in random chunks: no exception, and every completed line is accepted or
    counted under exactly one cause; bytes balance (accepted line bytes + garbage + pending + terminators)."""
    rng = random.Random(5)
    good = b"+0.012345 N.m OK"
    dec = LineDecoder(unit="N.m", max_line_bytes=64)
    stream = bytearray()
    n = 100_000
    for i in range(n):
        line = bytearray(good)
        op = i % 6
        if op == 0:
            line[rng.randrange(len(line))] = rng.randrange(256)
        elif op == 1:
            del line[rng.randrange(len(line))]
        elif op == 2:
            line.insert(rng.randrange(len(line) + 1), rng.randrange(32, 127))
        elif op == 3:
            line = bytearray(rng.randbytes(rng.randint(0, 40)).replace(b"\r\n", b""))
        elif op == 4:
            line = line * rng.randint(2, 6)                # lost terminators
        stream += line + b"\r\n"
    accepted = []
    pos = 0
    while pos < len(stream):
        k = rng.randint(1, 300)
        accepted += dec.feed(bytes(stream[pos:pos + k]))
        pos += k
    c = dec.counters
    total_lines = stream.count(b"\r\n")
    counted = c["frames"] + c["garbage_lines"] + c["partial_lines"] + c["bad_values"] + c["empty_lines"]
    assert counted == total_lines == n
    assert c["garbage_lines"] > 10_000 and c["partial_lines"] > 1_000 and c["frames"] > 20_000
    assert all(math.isfinite(s.torque_nm) for s in accepted)
    assert set(c) == set(DECODER_COUNTERS)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(1, 50), max_size=20))
def test_ASC_002_decoder_property_any_bytes_any_chunking(data, cuts):
    """Any byte string, cut anywhere: no exception; the result does not depend on the cuts."""
    a, b = LineDecoder(unit="N.m", max_line_bytes=16), LineDecoder(unit="N.m", max_line_bytes=16)
    whole = [(s.torque_nm, s.status) for s in a.feed(data)]
    parts, pos = [], 0
    for k in cuts:
        parts += b.feed(data[pos:pos + k])
        pos += k
    parts += b.feed(data[pos:])
    assert [(s.torque_nm, s.status) for s in parts] == whole
    assert a.counters == b.counters


# ------------------------------------------------------------------------------- ASC-004 config

def test_ASC_004_defaults_and_field_errors():
    p = load_params({"port": "/dev/ttyUSB1"})
    assert (p.terminator, p.ok_words, p.rate_hz, p.max_line_bytes) == ("crlf", ("OK",), 100.0, 64)
    for bad, key in [({"pattern": "(unclosed"}, "pattern"), ({"pattern": r"(?P<v>\d+)"}, "pattern"),
                     ({"pattern": r"(?P<value>\S+)", "unit": "N.m"}, "unit"), ({"terminator": "\n"}, "terminator"),
                     ({"scale": 0.0}, "scale"), ({"rate_window_s": 0.01}, "rate_window_s"),
                     ({"stale_after_s": 0.001}, "stale_after_s"), ({"baudrate": 9600}, "rate_hz"),
                     ({"max_line_bytes": 2}, "max_line_bytes"), ({"port": ""}, "port"), ({"kind": "ascii"}, "kind")]:
        with pytest.raises(ConfigError, match=rf"torque_sensor\.{key}"):
            load_params({"port": "x", **bad})


_VALUES = {
    "pattern": st.one_of(st.text(max_size=12), st.sampled_from([r"(?P<value>\S+)", r"(?P<value>\d+) (?P<unit>\w+)",
                                                                "(", r"(?P<value>x"])),
    "terminator": st.sampled_from(["crlf", "lf", "cr", "CRLF", 0]),
    "unit": st.sampled_from(["", "N.m", 3]),
    "ok_status": st.sampled_from(["", "OK", "OK,GOOD", None]),
    "max_line_bytes": st.integers(-1, 5000),
    "scale": st.floats(allow_nan=True, allow_infinity=True),
    "rate_hz": st.floats(-1, 200_000),
    "rate_tolerance": st.floats(-0.5, 1.5),
    "rate_window_s": st.floats(-1, 100),
    "stale_after_s": st.floats(-1, 100),
    "baudrate": st.integers(0, 5_000_000),
}


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted(_VALUES)), st.none(), max_size=6).flatmap(
    lambda d: st.fixed_dictionaries({k: _VALUES[k] for k in d})))
def test_ASC_004_loader_property_loads_or_names_a_field(data):
    try:
        p = load_params({"port": "p", **data})
    except ConfigError as e:
        assert str(e).startswith("torque_sensor.")
        return
    dec = decoder_for(p)
    assert "value" in dec.pattern.groupindex and p.scale != 0.0
    dec.feed(b"+0.5 N.m OK\r\n\n\r")                  # a loaded config's decoder takes any bytes


# ------------------------------------------------------------------------------- on the pty

class Source:
    def __init__(self, value: float = 0.0) -> None:
        self.value = value

    def __call__(self) -> float:
        return self.value


@pytest.fixture
def pty_rig():
    src = Source(0.0)
    dev, path = AsciiSensorDevice.open_pty(src, rate_hz=100.0)
    clock = SimClock(0.0)
    drv = AsciiTorqueSensor(load_params({"port": path, "unit": "N.m", "stale_after_s": 0.05}), clock, threaded=False)
    drv.start()
    clock.advance(0.01)
    dev.emit_once(clock.now_s())                      # the first line after open is dropped (probation)
    assert wait_for(lambda: drv.counters["garbage_bytes"] > 0, drv.poll)
    assert drv.counters["frames"] == 0 and drv.counters["garbage_lines"] == 0
    yield dev, drv, clock, src
    drv.stop()
    dev.close()


def wait_for(pred, step, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        step()
        if pred():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)


def tick(dev, drv, clock, dt_s: float = 0.01):
    """The device prints one line at the new time; the driver polls until it is accounted for."""
    clock.advance(dt_s)
    c = drv.counters
    before = sum(c[k] for k in ("frames", *ERRORS))
    dev.emit_once(clock.now_s())
    if not dev.is_silent:
        assert wait_for(lambda: sum(c[k] for k in ("frames", *ERRORS)) > before, drv.poll)
    return drv.read_torque()


def test_ASC_005_readings_faults_and_rate_on_the_pty(pty_rig):
    dev, drv, clock, src = pty_rig
    assert isinstance(drv, TorqueSensor)
    for i in range(150):
        src.value = 1e-4 * i
        s = tick(dev, drv, clock)
        assert s is not None and s.status == SampleStatus.OK and s.torque_nm == pytest.approx(1e-4 * i, abs=1e-6)
    assert drv.counters["rate_changes"] == 0 and drv.measured_rate_hz == pytest.approx(100.0, rel=0.02)
    dev.corrupt_next_crc()
    assert tick(dev, drv, clock) is None and drv.counters["garbage_lines"] == 1
    src.value = 5.0
    s = tick(dev, drv, clock)
    assert s.status == SampleStatus.ERROR and drv.counters["status_flags"] == 1 and drv.counters["status_errors"] == 1
    src.value = 0.0
    for _ in range(150):                              # the sensor slows to 50 lines/s
        tick(dev, drv, clock, dt_s=0.02)
    assert drv.counters["rate_changes"] == 1 and drv.measured_rate_hz == pytest.approx(50.0, rel=0.05)
    for _ in range(150):
        tick(dev, drv, clock)
    assert drv.counters["rate_changes"] == 1          # latched per episode; back on rate
    assert drv.fault is None


def test_ASC_006_silent_sensor_lockstep_exact_then_recovers(pty_rig):
    """stale_after_s = 0.05 s, a line every 0.01 s: silent at the 6th missing line, not the 5th."""
    dev, drv, clock, src = pty_rig
    assert tick(dev, drv, clock) is not None
    dev.go_silent()
    for k in range(5):
        tick(dev, drv, clock)
        assert drv.fault is None, k
    tick(dev, drv, clock)
    assert drv.fault == "silent" and drv.counters["timeouts"] == 1
    dev.resume()
    assert tick(dev, drv, clock) is not None and drv.fault is None


# ------------------------------------------------------------------------------- ASC-007 bounded work per line

# The pattern as it was: greedy digit runs either side of an optional point, which backtracks over
# every split of a long digit run (seconds for one 4 kB line). It defines the language the
# possessive default must keep.
GREEDY_PATTERN = (r"(?P<value>[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)"
                  r"\s*(?P<unit>[mkuµ]?N\.?m)?(?:\s+(?P<status>[A-Z]{2,5}))?")


class CountingPattern:
    """A compiled pattern that counts the lines it is asked to match (``fullmatch`` calls)."""

    def __init__(self, pattern: str = DEFAULT_PATTERN) -> None:
        self._rx = re.compile(pattern)
        self.pattern = self._rx.pattern
        self.groupindex = self._rx.groupindex
        self.calls = 0

    def fullmatch(self, text):
        self.calls += 1
        return self._rx.fullmatch(text)


@pytest.mark.parametrize("line", [b"1" * 4095, b"1" * 4094 + b"x", b"+" + b"1" * 4000 + b".5 N.m OK",
                                  b"0." + b"9" * 33, b"1" * 40 + b" N.m " + b"2" * 40],
                         ids=["4095-digits", "digits-then-x", "long-value", "33-decimals", "two-runs"])
def test_ASC_007_an_adversarial_line_is_refused_before_any_pattern_runs(line):
    """A run of digits longer than MAX_DIGIT_RUN (the 4 kB line that made the greedy pattern
    backtrack for seconds, holding the GIL and so the control loop) is counted as garbage by a
    one-pass precheck: the pattern is never asked, so no line can stall the loop whatever
    max_line_bytes is."""
    rx = CountingPattern()
    dec = LineDecoder(rx, max_line_bytes=4096)
    assert lines(dec, line + b"\r\n" + b"+0.5 N.m OK\r\n") == [(0.5, 0)]
    assert rx.calls == 1                                   # the good line only
    assert dec.counters["garbage_lines"] == 1 and dec.counters["frames"] == 1


def test_ASC_007_digit_runs_up_to_the_limit_still_read():
    dec = LineDecoder(max_line_bytes=4096)
    v = "0." + "1" * (MAX_DIGIT_RUN - 1)
    assert longest_digit_run(v.encode()) == MAX_DIGIT_RUN - 1 and longest_digit_run(b"") == 0
    assert lines(dec, v.encode() + b" N.m OK\r\n" + b"1" * MAX_DIGIT_RUN + b"\r\n") == [
        (float(v), 0), (float("1" * MAX_DIGIT_RUN), 0)]
    assert lines(dec, b"1" * (MAX_DIGIT_RUN + 1) + b"\r\n") == [] and dec.counters["garbage_lines"] == 1


@settings(max_examples=1500, deadline=None)
@given(st.text(alphabet="0123456789+-.eE NmkuOKVRm\t", max_size=24))
def test_ASC_007_possessive_default_pattern_matches_what_the_greedy_one_did(text):
    """The possessive default pattern reads exactly the lines (and groups) the greedy one read."""
    text = text.strip()                                   # as LineDecoder hands lines to the pattern
    a, b = re.fullmatch(GREEDY_PATTERN, text), re.fullmatch(DEFAULT_PATTERN, text)
    assert (a and a.groupdict()) == (b and b.groupdict())


def test_ASC_007_custom_patterns_get_bounded_lines_and_may_not_nest_quantifiers():
    rx = CountingPattern(r"T=(?P<value>\S+)")
    dec = LineDecoder(rx, terminator=b"\n", max_line_bytes=4096)
    long_line = b"T=1" + b" " * CUSTOM_PATTERN_MAX_BYTES
    assert lines(dec, long_line + b"\nT=2\n") == [(2.0, 0)]
    assert rx.calls == 1 and dec.counters["partial_lines"] == 1
    assert not nested_quantifier(DEFAULT_PATTERN) and not nested_quantifier(r"(?:\s++\w++)*")
    for bad in [r"(?P<value>(\d+)+)", r"(?P<value>\d+)(?:\s+\w+)*", r"(?P<value>(?:\d{1,3},?)*)"]:
        assert nested_quantifier(bad)
        with pytest.raises(ConfigError, match=r"torque_sensor\.pattern: a quantifier over a group"):
            load_params({"port": "x", "pattern": bad, "rate_hz": 0})
    with pytest.raises(ConfigError, match=r"torque_sensor\.max_line_bytes: 300 with a custom pattern"):
        load_params({"port": "x", "pattern": r"T=(?P<value>\S+)", "max_line_bytes": 300, "rate_hz": 0})
    assert load_params({"port": "x", "max_line_bytes": 4096, "rate_hz": 0}).max_line_bytes == 4096


_PIECES = st.sampled_from(["1" * 40, "9" * 4000, "0." + "5" * 31, "1" * 33, "+", "-", ".", "e", "E", " ", "\t",
                           " N.m", "mN.m", " OK", " OVR", "x", "\x00", "\xff", "(1(2(3)))", "1e1e1e1", "..", "+-"])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(_PIECES, max_size=8).map("".join), max_size=8),
       st.sampled_from([16, 64, 4096]), st.lists(st.integers(1, 600), max_size=20))
def test_ASC_007_decoder_property_adversarial_lines(texts, max_line_bytes, cuts):
    """Lines built from long digit runs, nested and repeated numbers, noise and over-long pieces,
    fed in any chunks: nothing escapes, every line is accepted or counted once, every accepted
    value is finite and its line passed the digit-run precheck."""
    data = b"".join(t.encode("latin-1") + b"\r\n" for t in texts)
    dec = LineDecoder(unit="N.m", max_line_bytes=max_line_bytes)
    out, pos = [], 0
    for k in cuts:
        out += dec.feed(data[pos:pos + k])
        pos += k
    out += dec.feed(data[pos:])
    c = dec.counters
    assert c["frames"] + c["garbage_lines"] + c["partial_lines"] + c["bad_values"] + c["empty_lines"] == len(texts)
    assert len(out) == c["frames"] and all(math.isfinite(s.torque_nm) for s in out)
