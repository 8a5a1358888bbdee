"""Rocket Lab (Sinclair Interplanetary) RW4-12 reaction wheel over RS-485: codec and driver (profile ``rw4-12``).

The dialect is NSP as Software ICD E400281 defines it, in the subset that a public driver written
from that ICD and run against the wheel uses (docs/wheels.md, ``## rw4-12``; the sources are listed
in tests/data/SOURCES.md). Framing and CRC are those of ``drivers.nsp`` (SLIP; CRC-16/MCRF4XX over
dest..data, appended little-endian); what differs from this project's ``rwdither-nsp`` dialect:

* RW4-001 control byte: poll 0x80, B 0x40 (unused here), **ACK 0x20**, command 0x1F. The wheel's reply
  echoes the poll bit: the owner's log shows a PING ACK with control 0xA0 and a NACKed WRITE_FILE
  with 0x88 (``rwdither-nsp`` acks in bit 6 and clears poll in a reply).
* RW4-002 commands: PING 0x00 (reply: ASCII identification), INIT 0x01 (data: u32 application start
  address, 0x20050000), PEEK 0x02, POKE 0x03, DIAGNOSTIC 0x04, CRC 0x06 (none used), READ_FILE 0x07
  (data: EDAC file address u8; reply: that address u8 + float32 SI value), WRITE_FILE 0x08 (data:
  file 0 u8 + mode u8 + float32 SI value: the command value).
* RW4-003 modes of file 0: IDLE 0x00, SPEED 0x03 (rad/s), MOMENTUM 0x11 (N-m-s), TORQUE 0x12 (N-m).
* EDAC files read: speed 0x15 (rad/s), momentum 0x16 (N-m-s), measured current 0x1F (A), VBUS 0x03
  (V), VCC 0x08 (V), temperatures 0x10..0x13 (deg C), inertia 0x28 (kg m^2).

The driver ``Rw412Wheel`` (a ``WheelBackend`` on ``drivers.base.PeriodicDevice``):

* RW4-004 boot (``_open``): PING (3 tries), INIT with the start address, PING (the application's
  identification, logged), READ_FILE inertia (the reply's
  layout checked: a wheel of another dialect is refused here), READ_FILE speed, WRITE_FILE torque 0.
  A wheel that answers in another dialect (its ACK in bit 6: ``rwdither-nsp``; a reply of another
  layout) is refused with one ``DriverError`` line naming the mismatch, never driven.
* RW4-005 cycle: WRITE_FILE torque (the held command plus the electronics dither at the cycle's time,
  clamped to ``torque_limit_nm`` and, after float32 rounding, never above it), READ_FILE speed, and
  READ_FILE measured current when ``torque_per_amp_nm_a`` > 0. The float speed is quantized by
  ``tach_format`` into the flight code's ``TachSample`` (the 12-bit tach the flight code
  compensates); the float itself is kept in ``drive_rate_rad_s`` (the bench's high-rate log).
  The dialect has no sample counter: every speed read that arrives is fresh (a frozen wheel is not
  seen here; the flight code's tach validation sees it).
* RW4-006 supervision as ``NspWheel``'s: failures counted, never raised; no byte for
  ``silent_timeout_s`` -> fault ``silent``; ``max_consecutive_errors`` failed cycles -> ``errors``
  (``port_lost`` after I/O errors); a fault latches and the wheel is commanded IDLE every cycle.
* RW4-007 ``stop()``: WRITE_FILE torque 0, WRITE_FILE IDLE, close.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from rwdither.drivers.base import DriverError
from rwdither.drivers.nsp import POLL_BIT, NspDecoder, Packet, encode_packet
from rwdither.drivers.nsp_wheel import NspTransport, SerialWheelCycle
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, build_table, integer, num, text
from rwdither.fsw.interfaces import SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

log = logging.getLogger(__name__)

ACK_BIT = 0x20              # RW4-001: bit 5
B_BIT = 0x40                # unused by this dialect; the rwdither-nsp dialect's ACK
HOST_ADDRESS = 0x11         # the owner's config ("factory-recommended host address")
WHEEL_ADDRESS = 0x20
INIT_ADDRESS = 0x20050000   # INIT's application start address
BITS_PER_BYTE = 10          # 8N1
F32_MAX = float(np.finfo(np.float32).max)


class Command(IntEnum):
    PING = 0x00
    INIT = 0x01
    PEEK = 0x02
    POKE = 0x03
    DIAGNOSTIC = 0x04
    CRC = 0x06
    READ_FILE = 0x07
    WRITE_FILE = 0x08


class Mode(IntEnum):
    IDLE = 0x00
    SPEED = 0x03
    MOMENTUM = 0x11
    TORQUE = 0x12


class File(IntEnum):
    COMMAND_VALUE = 0x00
    VBUS = 0x03
    VCC = 0x08
    TEMP0 = 0x10
    TEMP1 = 0x11
    TEMP2 = 0x12
    TEMP3 = 0x13
    SPEED = 0x15
    MOMENTUM = 0x16
    HALL_DIGITAL = 0x1B
    CURRENT = 0x1F
    INERTIA = 0x28


# A request or reply payload that is not the RW4-12 layout, one line naming what is wrong: a ValueError
# (never out of the driver, which counts it in ``bad_payloads``), so no class of its own (fsw/errors.py).
PayloadError = ValueError


# ------------------------------------------------------------------------------------------------
# codec (the SLIP/CRC pieces are drivers.nsp's)
# ------------------------------------------------------------------------------------------------
def decoder() -> NspDecoder:
    """A streaming decoder for this dialect (``Packet.ack`` from bit 5; bit 6 kept in ``spare``)."""
    return NspDecoder(ack_bit=ACK_BIT)


def encode_request(dest: int, src: int, command: int, data: bytes = b"") -> bytes:
    """A polled request from the host, SLIP framed (control = 0x80 | command)."""
    return encode_packet(dest, src, int(command), poll=True, ack=False, data=data, ack_bit=ACK_BIT)


def encode_reply(dest: int, src: int, command: int, ack: bool, data: bytes = b"", poll: bool = True) -> bytes:
    """The wheel's reply, SLIP framed: the request's poll bit echoed, ACK in bit 5 (0xA0 | command)."""
    return encode_packet(dest, src, int(command), poll=poll, ack=ack, data=data, ack_bit=ACK_BIT)


def f32(x: float) -> float:
    """``x`` rounded to float32 (finite values beyond its range saturate; inf and nan pass)."""
    if math.isfinite(x):
        x = min(max(x, -F32_MAX), F32_MAX)
    return float(np.float32(x))


def f32_within(x: float, limit: float) -> float:
    """``x`` as float32 with ``|result| <= limit`` (float32 rounding may not put more than the limit on
    the wire: one float32 step towards zero when it would)."""
    v = np.float32(min(max(x, -limit), limit))
    if abs(float(v)) > limit:
        v = np.nextafter(v, np.float32(0.0))
    return float(v)


def init_data(start_address: int = INIT_ADDRESS) -> bytes:
    return struct.pack("<I", start_address)


def parse_init(data: bytes) -> int:
    if len(data) != 4:
        raise PayloadError(f"INIT data is {len(data)} bytes, expected 4 (u32 start address)")
    return struct.unpack("<I", data)[0]


def read_file_data(file: int) -> bytes:
    return bytes((int(file),))


def parse_read_file(data: bytes) -> int:
    """READ_FILE request data -> the file address."""
    if len(data) != 1:
        raise PayloadError(f"READ_FILE data is {len(data)} bytes, expected 1 (file address)")
    return data[0]


def file_reply_data(file: int, value: float) -> bytes:
    """READ_FILE reply data: the file address + float32 value."""
    return struct.pack("<Bf", int(file), f32(value))


def parse_file_reply(data: bytes, file: int) -> float:
    """READ_FILE reply data -> the value (finite), for a request of ``file``; PayloadError otherwise."""
    if len(data) != 5:
        raise PayloadError(f"READ_FILE {file:#04x} reply is {len(data)} bytes ({data[:16].hex()}), "
                           f"expected 5 (file u8 + float32)")
    got, value = struct.unpack("<Bf", data)
    if got != file:
        raise PayloadError(f"READ_FILE {file:#04x} reply is for file {got:#04x}")
    if not math.isfinite(value):
        raise PayloadError(f"READ_FILE {file:#04x} reply value is {value!r}")
    return float(value)


def write_file_data(mode: int, value: float) -> bytes:
    """WRITE_FILE data: file 0 (command value) + mode + float32 SI value."""
    return struct.pack("<BBf", File.COMMAND_VALUE, int(mode), f32(value))


def parse_write_file(data: bytes) -> tuple[int, int, float]:
    """WRITE_FILE data -> (file, mode, value); PayloadError on another length."""
    if len(data) != 6:
        raise PayloadError(f"WRITE_FILE data is {len(data)} bytes, expected 6 (file u8 + mode u8 + float32)")
    file, mode, value = struct.unpack("<BBf", data)
    return file, mode, float(value)


def describe(pkt: Packet) -> str:
    """One line for logs: ``0x20->0x11 READ_FILE ACK data=...``."""
    try:
        name = Command(pkt.command).name
    except ValueError:
        name = hex(pkt.command)
    kind = "ACK" if pkt.ack else "no ACK"
    return f"{pkt.src:#04x}->{pkt.dest:#04x} {name} {kind} ctrl={pkt.control:#04x} data={pkt.data.hex()}"


# ------------------------------------------------------------------------------------------------
# parameters
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Rw412Params:
    """The ``serial_wheel`` section of a bench with an RW4-12 (profile ``rw4-12``)."""

    port: str = text(doc="pyserial URL: /dev/ttyUSB0, a pty path, socket://127.0.0.1:PORT")
    profile: str = text(doc="the wheel profile (rw4-12)", default="rw4-12")
    baudrate: int = integer(ge=1200, le=4_000_000, doc="UART rate, 8N1 (the wheel's: 115200)", default=115200)
    address: int = integer(ge=0, le=255, doc="NSP address of the wheel", default=WHEEL_ADDRESS)
    host_address: int = integer(ge=0, le=255, doc="NSP address of this host", default=HOST_ADDRESS)
    init_address: int = integer(ge=0, le=0xFFFFFFFF, doc="INIT's application start address", default=INIT_ADDRESS)
    poll_hz: float = num(ge=20, le=100, doc="poll cycle rate", default=50.0)
    reply_timeout_s: float = num(gt=0, le=0.5, doc="wait for each reply", default=0.006)
    torque_limit_nm: float = num(gt=0, ge=1e-6, le=100.0, doc="driver clamp on |setpoint| before encoding")
    torque_per_amp_nm_a: float = num(ge=0, le=100.0, doc="N-m per A of the measured current (the drive torque "
                                                         "reported); 0 = current not read", default=0.05)
    max_consecutive_errors: int = integer(ge=1, le=10_000, doc="failed cycles in a row -> fault 'errors'", default=5)
    silent_timeout_s: float = num(gt=0, doc="no byte from the wheel this long -> fault 'silent'", default=0.1)

    @property
    def exchanges_per_poll(self) -> int:
        return 3 if self.torque_per_amp_nm_a > 0 else 2

    def validate(self, path: str) -> None:
        if self.profile != "rw4-12":
            raise ConfigError(f"{path}.profile: {self.profile!r} is not rw4-12")
        if self.address == self.host_address:
            raise ConfigError(f"{path}.address: must differ from host_address {self.host_address:#04x}")
        period = 1.0 / self.poll_hz
        n = self.exchanges_per_poll
        if n * self.reply_timeout_s >= period:
            raise ConfigError(f"{path}.reply_timeout_s: {n} exchanges per poll must fit the period "
                              f"({n} x {self.reply_timeout_s:g} s >= {period:g} s)")
        if self.silent_timeout_s < period:
            raise ConfigError(f"{path}.silent_timeout_s: must be >= one poll period ({period:g} s)")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], path: str = "serial_wheel") -> Rw412Params:
        """Validate ``data``; absent keys take their fields' defaults (``port`` and ``torque_limit_nm`` have none)."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{path}: must be a mapping")
        return build_table(cls, data, path)


def exchange_bytes(torque_per_amp_nm_a: float = 0.05) -> dict[str, int]:
    """Framed bytes (no escapes; 2 END each) of each exchange of one poll, request + reply."""
    out = {"write_file": (3 + 6 + 2 + 2) * 2,              # the reply echoes the written record
           "read_speed": (3 + 1 + 2 + 2) + (3 + 5 + 2 + 2)}
    if torque_per_amp_nm_a > 0:
        out["read_current"] = out["read_speed"]
    return out


def bus_budget(baudrate: int = 115200, *, torque_per_amp_nm_a: float = 0.05, rate_hz: float = 50.0) -> dict:
    """Bytes and wire time of one poll (8N1), and the share of the line at ``rate_hz`` polls/s."""
    ex = exchange_bytes(torque_per_amp_nm_a)
    total = sum(ex.values())
    t = total * BITS_PER_BYTE / baudrate
    return {"exchanges": ex, "total_bytes": total, "poll_time_s": t, "max_poll_hz": 1.0 / t,
            "line_share": t * rate_hz}


_FAIL_STATUS = {"timeout": SampleStatus.TIMEOUT, "io": SampleStatus.TIMEOUT, "nack": SampleStatus.ERROR,
                "crc": SampleStatus.ERROR, "payload": SampleStatus.ERROR, "dialect": SampleStatus.ERROR}

COUNTERS = ("polls", "poll_slips", "requests", "replies", "acks", "nacks", "timeouts", "late_replies",
            "bad_payloads", "dialect_errors", "io_errors", "torque_clamps", "nonfinite_commands", "commands",
            "faults", "internal_errors", "frames", "crc_errors", "short_frames", "slip_errors",
            "oversize_frames", "garbage_bytes")


class Rw412Wheel(SerialWheelCycle):
    """RW4-12 backend (``WheelBackend``); see the module docstring. ``transport``: a byte link to use
    instead of opening ``params.port`` (lockstep: ``sim.rw4_12_device.Rw412WheelDevice.loopback``)."""

    def __init__(self, params: Rw412Params, tach_format: TachFormat, clock: Clock, threaded: bool = True,
                 transport: NspTransport | None = None) -> None:
        self.params = params
        self.tach_format = tach_format
        self.device_name = f"rw4-12-{params.address:#04x}"
        self.counters: dict[str, int] = {k: 0 for k in COUNTERS}
        super().__init__(clock, 1.0 / params.poll_hz, threaded=threaded)
        self.decoder = decoder()
        self.identity = ""
        self.inertia_kg_m2: float | None = None
        self.telemetry: dict[str, float] | None = None       # latest fresh readings: speed (rad/s), current (A)
        self.drive_rate_rad_s = 0.0                          # the wheel's float speed, unquantized
        self.last_setpoint_nm = 0.0
        self.max_lag_s = 0.0
        self.fault_detail: str | None = None
        self.rtt_log: list[tuple[float, str, float, str]] | None = None
        self._transport = transport
        self._own_transport = transport is None
        self._cmd: WheelCommand | None = None
        self._fault: str | None = None
        self._tach = TachSample(0.0, 0, 0, 0, SampleStatus.TIMEOUT)
        self._torque: TorqueSample | None = None
        self._seq = 0
        self._consecutive = 0
        self._heard_in_run = False
        self._last_rx_s = 0.0
        self._lock = threading.Lock()

    # ---------------------------------------------------------------------------------------
    # WheelBackend
    # ---------------------------------------------------------------------------------------
    def _where(self) -> str:
        return f"RW4-12 wheel {self.params.address:#04x} on {self.params.port}"

    def _opened(self) -> None:
        log.info("%s: %r, inertia %.4g kg m^2, torque mode", self._where(), self.identity, self.inertia_kg_m2)

    def _boot(self) -> None:
        """RW4-004. Boot exchanges may take ten reply timeouts (at least 0.1 s)."""
        timeout_s = max(10.0 * self.params.reply_timeout_s, 0.1)
        where = self._where()

        def step(label: str, command: Command, data: bytes = b"", tries: int = 1) -> Packet:
            outcome, pkt = "timeout", None
            for _ in range(tries):
                outcome, pkt = self._transact(command, data, timeout_s)
                if outcome == "ok":
                    return pkt
                if outcome == "dialect":
                    raise DriverError(f"{where}: answers {label} in another dialect: {self._dialect_text(pkt)}")
            hint = " (no reply: wrong port, address or baud rate?)" if outcome == "timeout" and label == "PING" else ""
            raise DriverError(f"{where}: {label} failed ({outcome}){hint}")

        def ident(pkt: Packet, label: str) -> str:
            # an RW4-12 names itself in ASCII (its bootloader: 'Sinclair Interplanetary Bootloader ...')
            text_ = pkt.data.decode("ascii", "replace")
            if not pkt.data or not text_.isprintable():
                raise DriverError(f"{where}: not the rw4-12 dialect: its {label} reply is {len(pkt.data)} bytes "
                                  f"({pkt.data[:16].hex(' ')}), not an ASCII identification")
            return text_

        boot_name = ident(step("PING", Command.PING, tries=3), "PING")       # the bootloader's (or application's)
        step("INIT", Command.INIT, init_data(self.params.init_address))
        self.identity = ident(step("PING after INIT", Command.PING), "PING after INIT")
        log.info("%s: %r, then %r", where, boot_name, self.identity)
        for label, file in (("READ_FILE inertia", File.INERTIA), ("READ_FILE speed", File.SPEED)):
            pkt = step(label, Command.READ_FILE, read_file_data(file))
            try:
                value = parse_file_reply(pkt.data, file)
            except PayloadError as e:
                self.counters["bad_payloads"] += 1
                raise DriverError(f"{where}: not the rw4-12 dialect: {e}") from e
            if file == File.INERTIA:
                if not value > 0:
                    raise DriverError(f"{where}: not the rw4-12 dialect: inertia file 0x28 reads {value:g}")
                self.inertia_kg_m2 = value
            else:
                self._take_speed(value, self.clock.now_s())
        step("WRITE_FILE torque 0", Command.WRITE_FILE, write_file_data(Mode.TORQUE, 0.0))

    @staticmethod
    def _dialect_text(pkt: Packet | None) -> str:
        if pkt is None:
            return "no reply"
        if pkt.spare & B_BIT:
            return (f"control {pkt.control:#04x} acks in bit 6 (0x40), the rwdither-nsp dialect, not rw4-12's "
                    f"bit 5 (0x20); reply data {pkt.data[:40]!r}: set serial_wheel.profile to the wheel's")
        return f"control {pkt.control:#04x}"

    def _close(self) -> None:
        """RW4-007: torque 0, IDLE, close the port."""
        if self._transport is not None:
            for mode in (Mode.TORQUE, Mode.IDLE):
                try:
                    self._transact(Command.WRITE_FILE, write_file_data(mode, 0.0))
                except Exception:  # noqa: BLE001 - stop() is called from finally blocks
                    self.counters["internal_errors"] += 1
                    log.exception("RW4-12 stop: %s 0 failed", mode.name)
            self.last_setpoint_nm = 0.0
        self._close_transport()
        self.counters["poll_slips"] = self.counters["overruns"]

    def read_drive_torque(self) -> TorqueSample | None:
        """Motor torque = measured current x ``torque_per_amp_nm_a`` (None when the current is not read)."""
        return self._torque if self.params.torque_per_amp_nm_a > 0 else None

    # ---------------------------------------------------------------------------------------
    # cycle
    # ---------------------------------------------------------------------------------------
    def _cycle_inner(self, t_s: float) -> None:
        self.counters["polls"] += 1
        rx_before = self._rx_marker()
        failure: str | None = None
        if self._fault is None:
            tq = f32_within(self.setpoint_nm(t_s), self.params.torque_limit_nm)   # RW4-005: clamped twice
            out, _ = self._transact(Command.WRITE_FILE, write_file_data(Mode.TORQUE, tq))
            self.last_setpoint_nm = tq
        else:
            out, _ = self._transact(Command.WRITE_FILE, write_file_data(Mode.IDLE, 0.0))
            self.last_setpoint_nm = 0.0
        if out != "ok":
            failure = out
        values: dict[str, float] = {}
        files = [("speed", File.SPEED)] + ([("current", File.CURRENT)] if self.params.torque_per_amp_nm_a > 0 else [])
        for name, file in files:
            out, pkt = self._transact(Command.READ_FILE, read_file_data(file))
            if out == "ok" and pkt is not None:
                try:
                    values[name] = parse_file_reply(pkt.data, file)
                except PayloadError as e:
                    self.counters["bad_payloads"] += 1
                    log.debug("RW4-12 wheel: %s", e)
                    out = "payload"
            if out != "ok":
                failure = failure or out
        if "speed" in values:
            self._take_speed(values["speed"], t_s)
        else:
            self._tach = TachSample(self._tach.t_s, self._tach.counts, self._tach.sign, self._seq,
                                    _FAIL_STATUS[failure or "timeout"])
        if "current" in values:
            self._torque = TorqueSample(t_s, values["current"] * self.params.torque_per_amp_nm_a, self._seq,
                                        SampleStatus.OK)
        if values:
            self.telemetry = {**(self.telemetry or {}), **values}
        heard = self._rx_marker() != rx_before
        if heard:
            self._last_rx_s = t_s
        self._supervise(t_s, failure, heard)

    def _take_speed(self, speed_rad_s: float, t_s: float) -> None:
        self._seq += 1
        self.drive_rate_rad_s = speed_rad_s
        self.telemetry = {**(self.telemetry or {}), "speed": speed_rad_s}
        counts, sign = self.tach_format.encode(speed_rad_s)
        self._tach = TachSample(t_s, counts, sign, self._seq, SampleStatus.OK)

    def _trip(self, reason: str, detail: str, t_s: float) -> None:
        self._fault = reason
        self.fault_detail = detail
        self.counters["faults"] += 1
        log.error("%s: fault %s (last failure: %s) at t=%.3f s: commanding IDLE", self._where(), reason, detail, t_s)
        self.last_setpoint_nm = 0.0
        self._transact(Command.WRITE_FILE, write_file_data(Mode.IDLE, 0.0))

    # ---------------------------------------------------------------------------------------
    # one request/reply exchange
    # ---------------------------------------------------------------------------------------
    def _transact(self, command: Command, data: bytes = b"", timeout_s: float | None = None
                  ) -> tuple[str, Packet | None]:
        """One polled request and its reply: (outcome, packet). outcome: ok, nack, dialect (a reply
        with bit 6 set and bit 5 clear: another dialect's ACK), timeout, crc, io. Never raises."""
        tr = self._transport
        if tr is None:
            return "io", None
        t_send = time.monotonic()
        try:
            outcome, pkt = self._exchange(tr, int(command), data,
                                          self.params.reply_timeout_s if timeout_s is None else timeout_s)
        except Exception as e:  # noqa: BLE001 - SerialException, OSError, ...
            self.counters["io_errors"] += 1
            log.warning("%s %s: I/O error: %r", self._where(), command.name, e)
            outcome, pkt = "io", None
        for k, v in self.decoder.counters.items():
            if k in self.counters:
                self.counters[k] = v
        if self.rtt_log is not None:
            self.rtt_log.append((t_send, command.name, time.monotonic() - t_send, outcome))
        return outcome, pkt

    def _exchange(self, tr: NspTransport, code: int, data: bytes, timeout_s: float) -> tuple[str, Packet | None]:
        stale = tr.drain() if hasattr(tr, "drain") else b""
        if stale:
            self._match(self.decoder.feed(stale), None)
        tr.write(encode_request(self.params.address, self.params.host_address, code, data))
        self.counters["requests"] += 1
        bad0 = self.decoder.bad_frames
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic() if tr.realtime else timeout_s
            chunk = tr.read(remaining) if remaining > 0 else b""
            if chunk:
                reply = self._match(self.decoder.feed(chunk), code)
                if reply is not None:
                    self.counters["replies"] += 1
                    if reply.ack:
                        self.counters["acks"] += 1
                        return "ok", reply
                    if reply.spare & B_BIT:
                        self.counters["dialect_errors"] += 1
                        return "dialect", reply
                    self.counters["nacks"] += 1
                    return "nack", reply
                if self.decoder.bad_frames != bad0:
                    return "crc", None
            elif not tr.realtime or time.monotonic() >= deadline:
                self.counters["timeouts"] += 1
                return "timeout", None

    def _match(self, pkts: list[Packet], code: int | None) -> Packet | None:
        """The reply to ``code`` among ``pkts`` (from the wheel to this host; the poll bit may be set,
        the wheel echoes it); everything else is counted as late."""
        reply = None
        for p in pkts:
            if (reply is None and code is not None and p.command == code
                    and p.src == self.params.address and p.dest == self.params.host_address):
                reply = p
            else:
                self.counters["late_replies"] += 1
        return reply


__all__ = ["ACK_BIT", "B_BIT", "Command", "File", "Mode", "PayloadError", "Rw412Params", "Rw412Wheel",
           "bus_budget", "decoder", "describe", "encode_reply", "encode_request", "exchange_bytes", "f32",
           "f32_within", "file_reply_data", "init_data", "parse_file_reply", "parse_init", "parse_read_file",
           "parse_write_file", "read_file_data", "write_file_data", "POLL_BIT"]
