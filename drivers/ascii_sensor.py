"""Reaction-torque sensor that streams one ASCII reading per line (sensors, DAQ front ends).

A line is matched (``re.fullmatch``, surrounding white space stripped) against a configurable
regular expression with a named ``value`` group and optional ``unit`` and ``status`` groups; lines
end with a configurable terminator. The work per line is bounded: a run of more than
``MAX_DIGIT_RUN`` digits is refused before any pattern runs, the default pattern never
backtracks, and a custom pattern gets lines of at most ``CUSTOM_PATTERN_MAX_BYTES`` (``load_params``
refuses one that nests quantifiers, ``nested_quantifier``). ``LineDecoder`` is the pure, streaming part (never raises,
every rejected line counted once under its cause); ``AsciiTorqueSensor`` is the driver, the native
``SerialTorqueSensor`` with this decoder in place of the frame decoder (same surface, threaded or
lockstep, same silence fault) plus a line-rate check.

Spec: ``docs/torque_sensor.md`` section 6.
"""
from __future__ import annotations

import logging
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rwdither.drivers.serial_sensor import COUNTER_NAMES as NATIVE_COUNTERS
from rwdither.drivers.serial_sensor import SerialTorqueSensor
from rwdither.drivers.torque_protocol import DecodedSample
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, build_table, choice, integer, num, text

log = logging.getLogger(__name__)

DEFAULT_PATTERN = (r"(?P<value>[-+]?+(?:[0-9]++(?:\.[0-9]*+)?+|\.[0-9]++)(?:[eE][-+]?+[0-9]++)?+)"
                   r"(?:\s*+(?P<unit>[mkuµ]?N\.?m))?+(?:\s++(?P<status>[A-Z]{2,5}))?+")
"""``+0.012345 N.m OK``: a decimal number, an optional unit (N.m, Nm, mN.m ...), an optional status word.

Every quantifier is possessive (``*+``, ``++``, ``?+``): the engine never backtracks into one, so a
line that does not match is refused in time linear in its length (greedy digit runs either side of
an optional point try every split of the run: seconds for a 4 kB run of digits)."""

MAX_DIGIT_RUN = 32
"""A line with a run of more digits than this is garbage before any pattern sees it (no torque
reading has 33 digits in a row; a run of noise or a stuck repeat does)."""

CUSTOM_PATTERN_MAX_BYTES = 256
"""A custom ``pattern`` is handed lines of at most this many bytes (longer ones are partial lines),
and ``load_params`` refuses a larger ``max_line_bytes`` with one: the pattern's work per line is
bounded by its length. The default pattern takes lines up to ``max_line_bytes`` (4096)."""

TERMINATORS = {"crlf": b"\r\n", "lf": b"\n", "cr": b"\r"}

STATUS_DEVICE = 0x01    # the line's status word is not one of ok_status
STATUS_UNIT = 0x02      # the line's unit is not the configured unit

DECODER_COUNTERS = (
    "frames",          # accepted lines (a value; possibly flagged by status or unit)
    "garbage_lines",   # lines that do not match the pattern, or are not ASCII text
    "partial_lines",   # lines longer than max_line_bytes (a lost terminator, a run of noise): dropped
    "bad_values",      # lines whose value group is not a finite number
    "unit_errors",     # lines with another unit than the configured one (flagged ERROR)
    "status_flags",    # lines whose status word is not an ok_status (flagged ERROR)
    "empty_lines",     # blank lines (idle fill), ignored
    "garbage_bytes",   # bytes not part of an accepted line (terminators excluded)
)


class LineDecoder:
    """Streaming line decoder; ``feed`` never raises on any byte string.

    Samples come out as ``DecodedSample(version=0, seq, t_device_us=0, torque_nm=value, status)``,
    ``seq`` counting accepted lines (modulo 2**16: a line format carries no sequence number, so
    the driver sees no gaps; lost lines show in the rate check). ``status`` holds ``STATUS_DEVICE``
    / ``STATUS_UNIT``. ``synced=False`` (a driver opening mid-stream) drops the first line
    unexamined: it is almost always the tail of a line, and its tail can still match the pattern
    with a wrong value (``0.012345`` -> ``2345``).
    """

    def __init__(self, pattern: str | re.Pattern = DEFAULT_PATTERN, terminator: bytes = b"\r\n", *,
                 unit: str = "", ok_status: tuple[str, ...] = ("OK",), max_line_bytes: int = 128,
                 synced: bool = True) -> None:
        self.pattern = re.compile(pattern) if isinstance(pattern, str) else pattern
        if not terminator:
            raise ValueError("terminator must not be empty")
        self.terminator = bytes(terminator)
        self.unit = unit
        self.ok_status = tuple(ok_status)
        self.max_line_bytes = int(max_line_bytes)
        custom = self.pattern.pattern != DEFAULT_PATTERN
        self._match_limit = min(self.max_line_bytes, CUSTOM_PATTERN_MAX_BYTES) if custom else self.max_line_bytes
        self.counters: dict[str, int] = {k: 0 for k in DECODER_COUNTERS}
        self._buf = bytearray()
        self._overlong = False
        self._probation = not synced
        self._seq = 0
        groups = self.pattern.groupindex
        self._has_unit = "unit" in groups
        self._has_status = "status" in groups

    @property
    def pending(self) -> int:
        return len(self._buf)

    def reset(self, synced: bool = False) -> None:
        """Drop a partial line (garbage); unless ``synced`` the next line is dropped unexamined."""
        self.counters["garbage_bytes"] += len(self._buf)
        self._buf.clear()
        self._overlong = False
        self._probation = not synced

    def feed(self, data: bytes) -> list[DecodedSample]:
        out: list[DecodedSample] = []
        self._buf += bytes(data)
        term, tl = self.terminator, len(self.terminator)
        start = 0
        buf = self._buf
        while True:
            i = buf.find(term, start)
            if i < 0:
                break
            line = bytes(buf[start:i])
            start = i + tl
            if self._overlong:                  # the tail of a line already counted as partial
                self._overlong = False
                self.counters["garbage_bytes"] += len(line)
                continue
            if self._probation:
                self._probation = False
                self.counters["garbage_bytes"] += len(line)
                continue
            if len(line) > self._match_limit:
                self.counters["partial_lines"] += 1
                self.counters["garbage_bytes"] += len(line)
                continue
            self._line(line, out)
        del buf[:start]
        # keep a possibly split terminator: up to tl - 1 bytes beyond the limit
        if len(buf) > self.max_line_bytes + tl - 1 or (self._overlong and len(buf) > tl - 1):
            if not self._overlong and not self._probation:
                self.counters["partial_lines"] += 1
            self._probation = False
            self._overlong = True
            keep = tl - 1
            drop = len(buf) - keep
            self.counters["garbage_bytes"] += drop
            del buf[:drop]
        return out

    def _line(self, line: bytes, out: list[DecodedSample]) -> None:
        c = self.counters
        try:
            txt = line.decode("ascii").strip()
        except UnicodeDecodeError:
            c["garbage_lines"] += 1
            c["garbage_bytes"] += len(line)
            return
        if not txt:
            c["empty_lines"] += 1
            c["garbage_bytes"] += len(line)
            return
        if longest_digit_run(line) > MAX_DIGIT_RUN:      # before any pattern: bounded work per line
            c["garbage_lines"] += 1
            c["garbage_bytes"] += len(line)
            return
        m = self.pattern.fullmatch(txt)
        if m is None:
            c["garbage_lines"] += 1
            c["garbage_bytes"] += len(line)
            return
        try:
            value = float(m.group("value"))
        except (TypeError, ValueError, IndexError):
            value = math.nan
        if not math.isfinite(value):
            c["bad_values"] += 1
            c["garbage_bytes"] += len(line)
            return
        status = 0
        if self.unit and self._has_unit and (m.group("unit") or "") != self.unit:
            c["unit_errors"] += 1
            status |= STATUS_UNIT
        if self._has_status and self.ok_status:
            word = m.group("status")
            if word is not None and word not in self.ok_status:
                c["status_flags"] += 1
                status |= STATUS_DEVICE
        c["frames"] += 1
        self._seq = (self._seq + 1) % 65536
        out.append(DecodedSample(0, self._seq, 0, value, status))


_DIGITS_ONLY = bytes(0x30 if 0x30 <= b <= 0x39 else 0x20 for b in range(256))


def longest_digit_run(line: bytes) -> int:
    """The length of the longest run of ASCII digits in ``line`` (no regex: one pass in C)."""
    return max(map(len, line.translate(_DIGITS_ONLY).split()), default=0)


def nested_quantifier(pattern: str) -> bool:
    """True if ``pattern`` repeats (``*``, ``+``, ``{m,n}``) something that itself holds a repeat,
    outside possessive quantifiers and atomic groups: the shape (``(a+)+``, ``(\\d{1,3},?)*``) whose
    backtracking grows exponentially with the line. Unparsable patterns are left to ``re.compile``."""
    try:
        from re import _constants as k  # type: ignore[attr-defined]
        from re import _parser  # type: ignore[attr-defined]
        tree = _parser.parse(pattern)
    except Exception:        # noqa: BLE001 - a private module of re; re.compile reports real errors
        return False

    def walk(items: Any, inside: bool) -> bool:
        for op, av in items:
            if op in (k.MAX_REPEAT, k.MIN_REPEAT):
                lo, hi, sub = av
                if hi > 1 and inside:
                    return True
                if walk(sub, inside or hi > 1):
                    return True
            elif op in (k.POSSESSIVE_REPEAT, k.ATOMIC_GROUP):
                if walk(av[2] if op == k.POSSESSIVE_REPEAT else av, False):
                    return True
            elif op == k.SUBPATTERN:
                if walk(av[3], inside):
                    return True
            elif op == k.BRANCH:
                if any(walk(b, inside) for b in av[1]):
                    return True
            elif op in (k.ASSERT, k.ASSERT_NOT):
                if walk(av[1], inside):
                    return True
            elif op == k.GROUPREF_EXISTS:
                if any(walk(b, inside) for b in av[1:] if b is not None):
                    return True
        return False

    return walk(tree, False)


@dataclass(frozen=True)
class AsciiSensorParams:
    """An ASCII streaming torque sensor (config section ``torque_sensor`` with ``kind: ascii``).

    ``torque_nm = scale * value - offset_nm``.
    """

    port: str = text(doc="pyserial URL: /dev/ttyUSB0, a pty path, socket://host:port")
    baudrate: int = integer(ge=1200, le=4_000_000, doc="line rate, bit/s", default=115200)
    pattern: str = text(doc="regular expression of one line: a named group value; optional unit, status",
                         default=DEFAULT_PATTERN)
    terminator: str = choice(*TERMINATORS, doc="line end: crlf, lf or cr", default="crlf")
    unit: str = text(doc="the unit the unit group must show ('' = not checked)", default="")
    ok_status: str = text(doc="comma-separated status words meaning valid ('' = not checked)", default="OK")
    max_line_bytes: int = integer(ge=4, le=4096, doc="a longer line is partial (dropped); at most "
                                                     "256 with a custom pattern", default=64)
    scale: float = num(doc="N-m per value unit", default=1.0)
    offset_nm: float = num(doc="zero-torque reading (after scaling), subtracted", default=0.0)
    timeout_s: float = num(gt=0, le=5, doc="threaded: the longest the port goes unread (the read "
                                           "period is the smaller of this and 5 ms)", default=0.05)
    stale_after_s: float = num(gt=0, le=60, doc="no line for this long -> silent", default=0.1)
    rate_hz: float = num(ge=0, le=100_000, doc="expected line rate (0 = not checked)", default=100.0)
    rate_tolerance: float = num(gt=0, lt=1, doc="a window's rate off by more than this fraction is a "
                                                "rate change", default=0.2)
    rate_window_s: float = num(gt=0, le=60, doc="the rate is measured over windows this long", default=1.0)

    @property
    def ok_words(self) -> tuple[str, ...]:
        return tuple(w.strip() for w in self.ok_status.split(",") if w.strip())

    def validate(self, path: str) -> None:
        if not self.port.strip():
            raise ConfigError(f"{path}.port: must not be empty")
        if self.scale == 0.0:
            raise ConfigError(f"{path}.scale: must be non-zero")
        try:
            rx = re.compile(self.pattern)
        except (re.error, RecursionError, OverflowError) as e:
            raise ConfigError(f"{path}.pattern: not a regular expression: {e}") from None
        if "value" not in rx.groupindex:
            raise ConfigError(f"{path}.pattern: needs a named group value: (?P<value>...)")
        if self.pattern != DEFAULT_PATTERN:
            if nested_quantifier(self.pattern):
                raise ConfigError(f"{path}.pattern: a quantifier over a group that holds another quantifier "
                                  f"backtracks exponentially on a bad line; make the inner one possessive "
                                  f"(++, *+) or the group atomic (?>...)")
            if self.max_line_bytes > CUSTOM_PATTERN_MAX_BYTES:
                raise ConfigError(f"{path}.max_line_bytes: {self.max_line_bytes} with a custom pattern; at most "
                                  f"{CUSTOM_PATTERN_MAX_BYTES} (the pattern's work per line is bounded by it)")
        if self.unit and "unit" not in rx.groupindex:
            raise ConfigError(f"{path}.unit: the pattern has no unit group to check it against")
        if self.rate_hz and self.rate_window_s * self.rate_hz < 5:
            raise ConfigError(f"{path}.rate_window_s: {self.rate_window_s:g} s holds fewer than 5 lines at "
                              f"{self.rate_hz:g} Hz; the rate check needs more")
        if self.rate_hz and self.stale_after_s * self.rate_hz < 1:
            raise ConfigError(f"{path}.stale_after_s: {self.stale_after_s:g} s is shorter than one line period "
                              f"at {self.rate_hz:g} Hz")
        line_bits = 10 * (self.max_line_bytes + len(TERMINATORS[self.terminator]))
        if self.rate_hz * line_bits > self.baudrate:
            raise ConfigError(f"{path}.rate_hz: {self.rate_hz:g} lines/s of up to {self.max_line_bytes} bytes "
                              f"need {self.rate_hz * line_bits:.0f} bit/s, more than baudrate {self.baudrate}")


def load_params(data: Mapping[str, Any], path: str = "torque_sensor") -> AsciiSensorParams:
    """Validate a ``torque_sensor`` mapping (without its ``kind``); absent keys take their fields' defaults."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: must be a mapping, got {type(data).__name__}")
    return build_table(AsciiSensorParams, data, path)


def decoder_for(p: AsciiSensorParams, synced: bool = True) -> LineDecoder:
    return LineDecoder(p.pattern, TERMINATORS[p.terminator], unit=p.unit, ok_status=p.ok_words,
                       max_line_bytes=p.max_line_bytes, synced=synced)


class AsciiTorqueSensor(SerialTorqueSensor):
    """ASCII line-stream torque sensor: the serial sensor driver with a ``LineDecoder``.

    Beyond the native driver's checks it measures the line rate over ``rate_window_s`` windows of
    its clock; a window whose rate differs from ``rate_hz`` by more than ``rate_tolerance`` counts
    one ``rate_changes`` (latched until a window is on rate again) and logs the measured rate. The
    ``status`` and ``unit`` flags make a sample ERROR (``status_errors``).
    """

    COUNTER_NAMES = tuple(k for k in NATIVE_COUNTERS if k not in (
        "crc_errors", "bad_length", "cobs_errors", "bad_version", "tail_recoveries", "gaps", "duplicates",
        "seq_resets")) + tuple(k for k in DECODER_COUNTERS if k not in NATIVE_COUNTERS) + ("rate_changes",)
    DECODER_ERRORS = ("garbage_lines", "partial_lines", "bad_values", "unit_errors")
    TRACKS_SEQ = False

    params: AsciiSensorParams

    def __init__(self, params: AsciiSensorParams, clock: Clock, threaded: bool = True,
                 *, reopen_interval_s: float = 0.5) -> None:
        super().__init__(params, clock, threaded, reopen_interval_s=reopen_interval_s)
        self._window_start_s: float | None = None
        self._window_lines = 0
        self._off_rate = False
        self.measured_rate_hz: float | None = None

    def _make_decoder(self) -> LineDecoder:
        return decoder_for(self.params, synced=False)

    def _ingest(self, data: bytes, t_s: float) -> int:
        n = super()._ingest(data, t_s)
        self._rate_check(n, t_s)
        return n

    def _rate_check(self, n: int, t_s: float) -> None:
        p = self.params
        if not p.rate_hz:
            return
        if self._window_start_s is None:
            self._window_start_s, self._window_lines = t_s, 0
            return
        self._window_lines += n
        span = t_s - self._window_start_s
        if span < p.rate_window_s:
            return
        rate = self._window_lines / span
        self.measured_rate_hz = rate
        self._window_start_s, self._window_lines = t_s, 0
        if abs(rate / p.rate_hz - 1.0) > p.rate_tolerance:
            if not self._off_rate:
                self._off_rate = True
                self._count_error("rate_changes", f"line rate {rate:.1f} Hz, expected {p.rate_hz:g} Hz")
        else:
            self._off_rate = False
