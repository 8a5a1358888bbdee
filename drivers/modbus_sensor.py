"""Reaction-torque sensor read over Modbus RTU (RS-485), with pymodbus as the client.

The usual interface of torque amplifiers and of the analog-input modules that digitize a
strain-gauge amplifier's output: the measurement sits in one or two 16-bit registers (holding
registers, function 0x03, or input registers, function 0x04), optionally beside a status register
with an overrange / fault bit. ``ModbusTorqueSensor`` polls it at ``poll_hz`` and serves the newest
value with the same surface as ``drivers.serial_sensor.SerialTorqueSensor`` (``read_torque``,
``poll``, ``fault``, ``silent``, ``counters``, ``last_sample``, ``start``/``stop``; threaded or
lockstep).

The frame layer is pure and separately testable: ``build_request``, ``decode_response`` (never
raises; returns the registers or the name of the failed check), ``registers_to_raw`` /
``raw_to_registers`` (data type, word and byte order) and ``bus_budget`` (how long one poll holds
the line, so a config whose poll rate the line cannot carry is refused). The driver uses pymodbus
for the transaction and ``decode_response`` both to say why a transaction that pymodbus gave up on
failed (CRC, short frame, wrong unit ...) and to check again every reply pymodbus accepts (its
function code, unit and byte count), so every failure is counted under its cause and no reply to
another request is served; after a failed poll the line settles before the next request, so a late
reply is not taken for the next poll's.
Spec: ``docs/torque_sensor.md`` section 5.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import crcmod.predefined
from rwdither.drivers.base import DriverError
from rwdither.drivers.serial_sensor import SensorSupervision
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, build_table, choice, flag, integer, num, text
from rwdither.fsw.interfaces import SampleStatus, TorqueSample

log = logging.getLogger(__name__)

FUNCTION_CODES = {"holding": 0x03, "input": 0x04}
DATA_TYPES = {"int16": (1, ">h"), "uint16": (1, ">H"), "int32": (2, ">i"), "float32": (2, ">f")}
REQUEST_SIZE = 8            # unit, function, address (2), count (2), CRC (2)
RESPONSE_OVERHEAD = 5       # unit, function, byte count, CRC (2)
EXCEPTION_SIZE = 5          # unit, function | 0x80, exception code, CRC (2)
MAX_SPAN = 16               # value and status registers within one read of at most 16 registers
BUS_LOAD_LIMIT = 0.8        # a poll may hold the line for at most 80 % of its period
SETTLE_MAX_BYTES = 1024     # after a failed poll, discard at most this many late bytes before the next request

_crc_modbus = crcmod.predefined.mkCrcFun("modbus")


def crc16_modbus(data: bytes) -> int:
    """CRC-16/MODBUS of ``data`` (poly 0x8005 reflected = 0xA001, init 0xFFFF, no final XOR; check
    value 0x4B37 for ``b"123456789"``). On the wire it is sent low byte first."""
    return _crc_modbus(bytes(data))


def with_crc(body: bytes) -> bytes:
    """``body`` + its CRC-16/MODBUS, low byte first (a complete RTU frame)."""
    return bytes(body) + crc16_modbus(body).to_bytes(2, "little")


def build_request(unit_id: int, function_code: int, address: int, count: int) -> bytes:
    """The 8-byte RTU read request (function 0x03 or 0x04)."""
    return with_crc(struct.pack(">BBHH", unit_id, function_code, address, count))


def response_size(count: int) -> int:
    """Bytes of the normal response to a read of ``count`` registers."""
    return RESPONSE_OVERHEAD + 2 * count


RESPONSE_ERRORS = ("short_frames", "bad_length", "crc_errors", "unit_errors", "bad_function", "exceptions")
"""The names ``decode_response`` returns for a rejected reply (each one counter of the driver)."""


def decode_response(frame: bytes, unit_id: int, function_code: int, count: int) -> list[int] | str:
    """Check one reply to a read of ``count`` registers; the registers or the failed check's name.

    In order: an exception reply (5 bytes, function | 0x80, valid CRC) -> ``exceptions``; fewer
    bytes than the reply needs -> ``short_frames``; more -> ``bad_length``; a wrong CRC ->
    ``crc_errors``; another unit -> ``unit_errors``; another function -> ``bad_function``; a byte
    count that is not ``2 * count`` -> ``bad_length``. Never raises.
    """
    try:
        frame = bytes(frame)
    except (TypeError, ValueError):
        return "bad_length"
    n = len(frame)
    if (n == EXCEPTION_SIZE and frame[1] == (function_code | 0x80)
            and crc16_modbus(frame[:-2]) == int.from_bytes(frame[-2:], "little")):
        return "exceptions"
    want = response_size(count)
    if n < want:
        return "short_frames"
    if n > want:
        return "bad_length"
    if crc16_modbus(frame[:-2]) != int.from_bytes(frame[-2:], "little"):
        return "crc_errors"
    if frame[0] != unit_id:
        return "unit_errors"
    if frame[1] != function_code:
        return "bad_function"
    if frame[2] != 2 * count:
        return "bad_length"
    return [int.from_bytes(frame[3 + 2 * i:5 + 2 * i], "big") for i in range(count)]


def _register_bytes(regs: list[int], word_order: str, byte_order: str) -> bytes:
    words = list(regs) if word_order == "big" else list(reversed(regs))
    out = bytearray()
    for w in words:
        b = (int(w) & 0xFFFF).to_bytes(2, "big")
        out += b if byte_order == "big" else b[::-1]
    return bytes(out)


def registers_to_raw(regs: list[int], data_type: str, word_order: str = "big", byte_order: str = "big") -> float:
    """The value held in ``regs`` (1 or 2 registers) as ``data_type``.

    ``word_order``: which register holds the most significant word (``big``: the first, the Modbus
    convention "ABCD"; ``little``: the second, "CDAB"). ``byte_order``: byte order within a register
    (``big`` is the Modbus standard; ``little`` swaps each register's two bytes, "BADC"/"DCBA").
    """
    n, fmt = DATA_TYPES[data_type]
    if len(regs) != n:
        raise ValueError(f"{data_type} needs {n} register(s), got {len(regs)}")
    return float(struct.unpack(fmt, _register_bytes(regs, word_order, byte_order))[0])


def raw_to_registers(value: float, data_type: str, word_order: str = "big", byte_order: str = "big") -> list[int]:
    """The registers that hold ``value`` (the inverse of ``registers_to_raw``; integers are rounded
    and saturated at the type's limits, what a device does)."""
    n, fmt = DATA_TYPES[data_type]
    if data_type == "float32":
        try:
            b = struct.pack(fmt, float(value))
        except OverflowError:
            b = struct.pack(fmt, math.copysign(math.inf, value))
    else:
        lo, hi = int_limits(data_type)
        v = int(round(value)) if math.isfinite(value) else (hi if value > 0 else lo)
        b = struct.pack(fmt, min(hi, max(lo, v)))
    words = [int.from_bytes(b[2 * i:2 * i + 2], "big") for i in range(n)]
    if byte_order != "big":
        words = [((w & 0xFF) << 8) | (w >> 8) for w in words]
    return words if word_order == "big" else list(reversed(words))


def int_limits(data_type: str) -> tuple[int, int]:
    return {"int16": (-32768, 32767), "uint16": (0, 65535), "int32": (-(1 << 31), (1 << 31) - 1)}[data_type]


@dataclass(frozen=True)
class ModbusSensorParams:
    """A Modbus RTU torque sensor (config section ``torque_sensor`` with ``kind: modbus``).

    ``torque_nm = scale * raw - offset_nm`` where ``raw`` is the register value as ``data_type``.
    """

    port: str = text(doc="pyserial URL of the RS-485 adapter: /dev/ttyUSB0, a pty path")
    baudrate: int = integer(ge=1200, le=4_000_000, doc="line rate, bit/s", default=115200)
    parity: str = choice("N", "E", "O", doc="parity (Modbus default E; many sensors N)", default="N")
    stopbits: int = integer(ge=1, le=2, doc="stop bits", default=1)
    unit_id: int = integer(ge=1, le=247, doc="Modbus slave address of the sensor", default=1)
    function: str = choice("holding", "input", doc="holding registers (0x03) or input registers (0x04)",
                           default="holding")
    register: int = integer(ge=0, le=65535, doc="address of the value's first register (0-based, "
                                                "as on the wire: register 40001 is 0)", default=0)
    data_type: str = choice(*DATA_TYPES, doc="type of the value", default="float32")
    word_order: str = choice("big", "little", doc="32-bit types: big = first register most significant", default="big")
    byte_order: str = choice("big", "little", doc="bytes within a register: big is the standard", default="big")
    scale: float = num(doc="N-m per raw unit", default=1.0)
    offset_nm: float = num(doc="zero-torque reading (after scaling), subtracted", default=0.0)
    status_register: int = integer(ge=-1, le=65535, doc="register holding status bits; -1 = none", default=-1)
    status_mask: int = integer(ge=1, le=0xFFFF, doc="status bits meaning overrange / not valid", default=0xFFFF)
    saturation_is_overrange: bool = flag(doc="integer types: a raw value at the type's limit is an "
                                             "overrange (ADC modules saturate there)", default=True)
    poll_hz: float = num(gt=0, le=1000, doc="polls per second", default=100.0)
    timeout_s: float = num(gt=0, le=5, doc="wait for a reply this long", default=0.05)
    stale_after_s: float = num(gt=0, le=60, doc="no valid reading for this long -> silent", default=0.1)
    turnaround_s: float = num(ge=0, le=1, doc="the sensor's reply delay, for the bus budget", default=0.002)

    @property
    def function_code(self) -> int:
        return FUNCTION_CODES[self.function]

    @property
    def value_count(self) -> int:
        return DATA_TYPES[self.data_type][0]

    @property
    def read_span(self) -> tuple[int, int]:
        """(first register, count) of the one read that covers the value and the status register."""
        lo, hi = self.register, self.register + self.value_count - 1
        if self.status_register >= 0:
            lo, hi = min(lo, self.status_register), max(hi, self.status_register)
        return lo, hi - lo + 1

    def validate(self, path: str) -> None:
        if not self.port.strip():
            raise ConfigError(f"{path}.port: must not be empty")
        if self.scale == 0.0:
            raise ConfigError(f"{path}.scale: must be non-zero")
        if self.register + self.value_count > 65536:
            raise ConfigError(f"{path}.register: a {self.data_type} at {self.register} runs past register 65535")
        s = self.status_register
        if s >= 0:
            if self.register <= s < self.register + self.value_count:
                raise ConfigError(f"{path}.status_register: {s} overlaps the value's register(s)")
            if self.read_span[1] > MAX_SPAN:
                raise ConfigError(f"{path}.status_register: {s} is more than {MAX_SPAN} registers from the "
                                  f"value at {self.register} (one read covers both)")
        b = bus_budget(self)
        if b.transaction_s > BUS_LOAD_LIMIT / self.poll_hz:
            raise ConfigError(
                f"{path}.poll_hz: {self.poll_hz:g} Hz is more than the line carries: one poll holds "
                f"{b.transaction_s * 1e3:.2f} ms at {self.baudrate} baud ({b.char_bits} bits a character), "
                f"at most {b.max_poll_hz:.0f} Hz at {BUS_LOAD_LIMIT:.0%} line load")
        if self.timeout_s < b.transaction_s:
            raise ConfigError(f"{path}.timeout_s: {self.timeout_s:g} s is shorter than one poll "
                              f"({b.transaction_s * 1e3:.2f} ms): every reply would time out")


@dataclass(frozen=True)
class BusBudget:
    """How long one poll holds the RS-485 line (request, silent intervals, sensor turnaround, reply)."""

    char_bits: int          # start + 8 data + parity + stop
    request_bytes: int
    response_bytes: int
    gap_s: float            # the 3.5-character silent interval that ends an RTU frame (1.75 ms above 19200 baud)
    transaction_s: float    # request + gap + turnaround + response + gap
    max_poll_hz: float      # at BUS_LOAD_LIMIT line load
    load: float             # fraction of the line a poll at poll_hz uses


def bus_budget(p: ModbusSensorParams) -> BusBudget:
    """The line time of one poll at ``p.baudrate`` (Modbus over serial line, V1.02, 2.5.1.1)."""
    char_bits = 1 + 8 + (0 if p.parity == "N" else 1) + p.stopbits
    char_s = char_bits / p.baudrate
    gap_s = 3.5 * char_s if p.baudrate <= 19200 else 1.75e-3
    req, resp = REQUEST_SIZE, response_size(p.read_span[1])
    t = (req + resp) * char_s + 2 * gap_s + p.turnaround_s
    return BusBudget(char_bits, req, resp, gap_s, t, BUS_LOAD_LIMIT / t, t * p.poll_hz)


def load_params(data: Mapping[str, Any], path: str = "torque_sensor") -> ModbusSensorParams:
    """Validate a ``torque_sensor`` mapping (without its ``kind``); absent keys take their fields' defaults."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: must be a mapping, got {type(data).__name__}")
    return build_table(ModbusSensorParams, data, path)


COUNTER_NAMES = (
    "requests",        # polls sent
    "frames",          # valid replies with a value
    "no_response",     # polls that got no byte back before timeout_s
    *RESPONSE_ERRORS,  # rejected replies, by cause (decode_response)
    "garbage_bytes",   # bytes on the line outside any reply (drained before a request)
    "late_replies",    # bursts of bytes after a failed poll's timeout (a late reply): discarded
    "status_errors",   # readings whose status register had a status_mask bit set
    "range_errors",    # readings at an integer type's limit (saturation) or non-finite
    "overwritten",     # readings replaced by a newer one before read_torque collected them
    "timeouts",        # transitions into the silent state (one per outage)
    "serial_errors",   # pyserial / OS / pymodbus connection errors
    "reopens",         # successful reopens after an error
    "overruns",        # poll slots skipped because the host (or a long timeout) fell behind
)


class ModbusTorqueSensor(SensorSupervision):
    """Modbus RTU reaction-torque sensor; implements ``TorqueSensor.read_torque()``.

    ``clock`` (``now_s()``) stamps each reading when its reply is complete and measures silence. A
    sensor that does not answer, answers with an exception, or answers with frames that fail their
    checks gives no reading; after ``stale_after_s`` without one it is ``silent`` (``fault``), the
    same fault as the native driver's.
    """

    _SILENCE = "no valid reading"
    device_name = "modbus-sensor"

    def __init__(self, params: ModbusSensorParams, clock: Clock, threaded: bool = True,
                 *, reopen_interval_s: float = 0.5) -> None:
        self.params = params
        self.reopen_interval_s = float(reopen_interval_s)
        self.counters: dict[str, int] = {k: 0 for k in COUNTER_NAMES}
        super().__init__(clock, 1.0 / params.poll_hz, threaded=threaded)
        self.budget = bus_budget(params)
        self._first, self._count = params.read_span
        self._lock = threading.Lock()
        self._client: Any = None
        self._latest: TorqueSample | None = None
        self._last: TorqueSample | None = None
        self._last_raw: float | None = None
        self._seq = 0
        self._last_frame_s: float | None = None
        self._started_s: float | None = None
        self._silent_latched = False
        self._next_reopen_s = 0.0
        self._next_poll_s = 0.0
        self._poll_t0: float | None = None
        self._poll_k = 0
        self._fault: str | None = None
        self._rx: list[bytes] = []
        self.last_request: bytes | None = None

    # ---------------------------------------------------------------- the device base
    def _open(self) -> None:
        """``start()``: open the port (``DriverError`` if it cannot); the first poll is due at once."""
        err = self._open_client()
        if err is not None:
            raise DriverError(f"torque sensor: cannot open {self.params.port!r}: {err}")
        self._started_s = self.clock.now_s()
        self._next_poll_s = self._started_s
        self._poll_t0 = None
        self._poll_k = 0

    def _close(self) -> None:
        self._close_client()

    def _cycle(self, t_s: float) -> None:
        """One poll (a reading in ``_new_samples``, 0 or 1). On the own thread every cycle polls (the
        base paces it at ``poll_hz`` and counts skipped periods in ``overruns``); in lockstep
        (``poll()``, every tick of the caller) only when a poll is due on the clock."""
        period = 1.0 / self.params.poll_hz
        if not self.threaded:
            now = self.clock.now_s()
            if now + 1e-9 * period < self._next_poll_s:
                self._update_silent(now)
                return
        self._new_samples = self._transact()
        now = self.clock.now_s()
        if not self.threaded:
            self._advance_schedule(now, period)
        self._update_silent(now)

    # ---------------------------------------------------------------- status
    @property
    def last_raw(self) -> float | None:
        """The newest register value as ``data_type``, before scale and offset."""
        return self._last_raw

    # ---------------------------------------------------------------- internals
    def _advance_schedule(self, now: float, period: float) -> None:
        """The next poll: one period after the previous slot (slots count from the first poll);
        slots the host (or a long timeout) overran are skipped and counted in ``overruns``."""
        if self._poll_t0 is None:
            self._poll_t0, self._poll_k = now, 0
        self._poll_k += 1
        due = self._poll_t0 + self._poll_k * period
        if now > due + 1e-9 * period:
            missed = int((now - due) / period) + 1
            self.counters["overruns"] += 1
            self._poll_k += missed
            due = self._poll_t0 + self._poll_k * period
        self._next_poll_s = due

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if sending:
            self.last_request = bytes(data)
        else:
            self._rx.append(bytes(data))
        return data

    def _open_client(self) -> str | None:
        from pymodbus.client import ModbusSerialClient
        from pymodbus.framer import FramerType
        _quiet_pymodbus()
        p = self.params
        client = ModbusSerialClient(p.port, framer=FramerType.RTU, baudrate=p.baudrate, parity=p.parity,
                                    stopbits=p.stopbits, bytesize=8, timeout=p.timeout_s, retries=0,
                                    reconnect_delay=0, trace_packet=self._trace)
        try:
            ok = client.connect()
        except Exception as e:   # noqa: BLE001 - pyserial raises assorted types on open
            ok, err = False, str(e)
        else:
            err = "open failed"
        if not ok:
            self._count_error("serial_errors", f"open {p.port!r} failed: {err}")
            try:
                client.close()
            except Exception:    # noqa: BLE001
                pass
            self._fault = f"serial: {err}"
            return err
        sock = getattr(client, "socket", None)
        try:
            if sock is not None:
                sock.reset_input_buffer()     # a backlog queued while nobody listened is stale
        except Exception:        # noqa: BLE001
            pass
        self._client = client
        self._fault = None
        log.info("torque sensor: Modbus RTU on %s at %d baud, unit %d, %s registers %d..%d, %.1f %% line load",
                 p.port, p.baudrate, p.unit_id, p.function, self._first, self._first + self._count - 1,
                 100 * self.budget.load)
        return None

    def _close_client(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            try:
                client.close()
            except Exception as e:   # noqa: BLE001
                self._count_error("serial_errors", f"close failed: {e}")

    def _try_reopen(self, now_s: float) -> None:
        if now_s < self._next_reopen_s:
            return
        if self._open_client() is not None:
            self._next_reopen_s = now_s + self.reopen_interval_s
            return
        self.counters["reopens"] += 1

    def _on_port_error(self, e: BaseException) -> None:
        self._fault = f"serial: {e}"
        self._count_error("serial_errors", f"port {self.params.port!r}: {e!r}; closing, reopen in "
                                           f"{self.reopen_interval_s:g} s")
        self._close_client()
        self._next_reopen_s = self.clock.now_s() + self.reopen_interval_s

    def _drain(self) -> None:
        sock = getattr(self._client, "socket", None)
        if sock is None:
            return
        waiting = sock.in_waiting
        if waiting:
            junk = sock.read(waiting)
            self._count_error("garbage_bytes", f"{len(junk)} stray byte(s) on the line before a poll", n=len(junk))

    def _transact(self) -> int:
        """One poll: request, reply, checks. Returns 1 if a reading was stored. Never raises."""
        from pymodbus.exceptions import ConnectionException, ModbusException
        if self._client is None:
            self._try_reopen(self.clock.now_s())
            if self._client is None:
                return 0
        p = self.params
        self._rx = []
        self.counters["requests"] += 1
        read = (self._client.read_holding_registers if p.function == "holding"
                else self._client.read_input_registers)
        try:
            self._drain()
            rr = read(self._first, count=self._count, device_id=p.unit_id)
        except ConnectionException as e:
            self._on_port_error(e)
            return 0
        except ModbusException:
            self._classify_failure()
            return self._settle()
        except (OSError, ValueError, TypeError, AttributeError) as e:
            self._on_port_error(e)
            return 0
        except Exception:        # noqa: BLE001 - pymodbus decoding a malformed PDU: a rejected reply
            self._classify_failure()
            return self._settle()
        regs = self._verify(rr)
        if regs is None:
            return self._settle()
        return self._accept(regs, self.clock.now_s())

    def _verify(self, rr: Any) -> list[int] | None:
        """The registers of the reply pymodbus accepted, or None (counted) if it is not the reply to
        this request. pymodbus matches an RTU reply by unit id and length only, so the reply's own
        bytes (the buffer pymodbus framed it from) are checked again with ``decode_response``: one
        complete frame, this unit, this function code, ``2 * count`` data bytes, nothing else."""
        p = self.params
        rx = self._rx[-1] if self._rx else b""
        fc = getattr(rr, "function_code", None)
        if rr.isError():
            if fc != (p.function_code | 0x80):
                self._count_error("bad_function", f"exception reply to function {fc!r}: {rx[:32].hex(' ')}")
            else:
                self._count_error("exceptions", f"exception reply {getattr(rr, 'exception_code', '?')}")
            return None
        if fc != p.function_code:
            self._count_error("bad_function", f"reply with function {fc!r}, {p.function_code} asked: "
                                              f"{rx[:32].hex(' ')}")
            return None
        if getattr(rr, "dev_id", p.unit_id) != p.unit_id:
            self._count_error("unit_errors", f"reply from unit {rr.dev_id!r}, {p.unit_id} asked")
            return None
        verdict = decode_response(rx, p.unit_id, p.function_code, self._count)
        regs = list(getattr(rr, "registers", []) or [])
        if isinstance(verdict, str):
            self._count_error(verdict, f"reply rejected ({verdict}): {rx[:32].hex(' ')}")
            return None
        if verdict != regs[:self._count] or len(regs) < self._count:
            self._count_error("bad_length", f"{len(regs)} registers, {self._count} asked")
            return None
        return verdict

    def _settle(self) -> int:
        """After a poll without an accepted reply: listen until the line has been quiet for
        ``timeout_s`` and discard what arrives (``late_replies``), so a reply that comes after its
        poll's timeout cannot be taken for the next poll's. Bounded: at most ``SETTLE_MAX_BYTES``
        are read, for at most ``4 * timeout_s`` (a babbling line is left to the next poll's drain).
        Returns 0 (no reading)."""
        sock = getattr(self._client, "socket", None)
        if sock is None:
            return 0
        got = bytearray()
        give_up = time.monotonic() + 4 * self.params.timeout_s    # a babbling line: left to the drain
        try:
            while len(got) < SETTLE_MAX_BYTES and time.monotonic() < give_up and not self.stopping:
                b = sock.read(1)                 # the port's timeout is timeout_s
                if not b:
                    break
                got += b
                waiting = min(int(sock.in_waiting), SETTLE_MAX_BYTES - len(got))
                if waiting > 0:
                    got += sock.read(waiting)
        except (OSError, ValueError, TypeError, AttributeError) as e:
            self._on_port_error(e)
            return 0
        if got:
            self._count_error("late_replies", f"{len(got)} byte(s) after a poll's timeout, discarded: "
                                              f"{bytes(got[:32]).hex(' ')}")
        return 0

    def _classify_failure(self) -> None:
        """pymodbus gave up on a reply: name the cause from the bytes that came back."""
        rx = max(self._rx, key=len) if self._rx else b""
        if not rx:
            self._count_error("no_response", f"no reply within {self.params.timeout_s:g} s")
            return
        p = self.params
        verdict = decode_response(rx, p.unit_id, p.function_code, self._count)
        if isinstance(verdict, list):
            verdict = "bad_length"       # pymodbus refused a frame that passes our checks: count it anyway
        self._count_error(verdict, f"reply rejected ({verdict}): {rx[:32].hex(' ')}")

    def _accept(self, regs: list[int], t_s: float) -> int:
        p = self.params
        c = self.counters
        off = p.register - self._first
        raw = registers_to_raw(regs[off:off + p.value_count], p.data_type, p.word_order, p.byte_order)
        status = SampleStatus.OK
        if p.data_type != "float32" and p.saturation_is_overrange and raw in int_limits(p.data_type):
            status = SampleStatus.ERROR
            self._count_error("range_errors", f"raw value {raw:g} at the {p.data_type} limit (overrange)")
        torque = p.scale * raw - p.offset_nm
        if not math.isfinite(torque):
            status = SampleStatus.ERROR
            self._count_error("range_errors", f"non-finite torque {raw!r}")
        if p.status_register >= 0:
            word = regs[p.status_register - self._first]
            if word & p.status_mask:
                status = SampleStatus.ERROR
                self._count_error("status_errors", f"status register 0x{word:04x}")
        c["frames"] += 1
        self._seq = (self._seq + 1) % 65536
        sample = TorqueSample(t_s=t_s, torque_nm=torque, seq=self._seq, status=status)
        with self._lock:
            if self._latest is not None:
                c["overwritten"] += 1
            self._latest = sample
            self._last = sample
            self._last_raw = raw
            self._last_frame_s = t_s
            self._silent_latched = False
        return 1

    def _count_error(self, name: str, msg: str, n: int = 1) -> None:
        before = self.counters[name]
        self.counters[name] = before + n
        if self.counters[name].bit_length() > before.bit_length():
            log.warning("torque sensor: %s (%s #%d)", msg, name, self.counters[name])


def _quiet_pymodbus() -> None:
    """pymodbus logs every failed transaction; the driver counts them and logs throttled itself."""
    lg = logging.getLogger("pymodbus")
    if lg.level == logging.NOTSET:
        lg.setLevel(logging.CRITICAL)
