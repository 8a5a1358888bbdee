"""NSP (NanoSatellite Protocol) codec shared by the serial wheel backend and the wheel emulator.

Wire format (NSP-001 .. NSP-006, see docs/serial_wheel.md)::

    END [destination][source][control][data ...][crc_lo][crc_hi] END      (SLIP escaped in between)

* NSP-001 framing: SLIP (END 0xC0, ESC 0xDB, ESC_END 0xDC, ESC_ESC 0xDD) via ``sliplib``; a frame
  starts and ends with END, so a receiver can resynchronize on any END.
* NSP-002 CRC: CRC-16/MCRF4XX (poly 0x1021 reflected, init 0xFFFF, no final XOR; check value
  0x6F91 for ``b"123456789"``) over destination..data, appended little-endian; via ``crcmod``.
* NSP-003 control byte: poll 0x80 (a reply is requested), B/ACK 0x40 (in a reply: set = ACK,
  clear = NACK), command 0x1F.
* NSP-004 values are little-endian; command, mode and telemetry layouts come from
  ``configs/nsp.yaml`` (``NspTable``), so a wheel variant is a table change.
* NSP-005 the streaming decoder never raises: every byte it throws away is counted.

A property of a CRC without final XOR: ``crc16(M + crc_le(M)) == 0``, so a frame with one spurious
0x00 after its CRC still checks (as a packet with one more data byte). Payload lengths are
therefore checked by the table (``unpack_telemetry``, ``unpack_mode``), never assumed.
"""
from __future__ import annotations

import logging
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import crcmod.predefined
import numpy as np
import sliplib
from rwdither.fsw.config import (
    ConfigError,
    build_table,
    choice,
    integer,
    key_text,
    load_yaml_text,
    num,
    read_text_file,
    short_repr,
    text,
)

log = logging.getLogger(__name__)

END = 0xC0
ESC = 0xDB
ESC_END = 0xDC
ESC_ESC = 0xDD
_END_B = bytes((END,))

POLL_BIT = 0x80
ACK_BIT = 0x40
ACK_BITS = (0x40, 0x20)     # this project's dialect acks in bit 6, Sinclair's NSP (RW4-12) in bit 5
COMMAND_MASK = 0x1F

HEADER_BYTES = 3            # destination, source, control
CRC_BYTES = 2
MIN_PACKET_BYTES = HEADER_BYTES + CRC_BYTES

_crc16 = crcmod.predefined.mkPredefinedCrcFun("crc-16-mcrf4xx")


def crc16(data: bytes) -> int:
    """NSP-002: CRC-16/MCRF4XX of ``data`` (0..0xFFFF); ``crc16(b"123456789") == 0x6F91``."""
    return _crc16(bytes(data))


@dataclass(frozen=True, slots=True)
class Packet:
    """One decoded NSP packet (CRC already checked). ``data`` is the unescaped payload."""

    dest: int
    src: int
    command: int
    poll: bool
    ack: bool
    data: bytes = b""
    ack_bit: int = ACK_BIT      # the dialect's ACK bit (0x40 here; 0x20 in Sinclair's NSP, drivers/rw4_12.py)
    spare: int = 0              # the control bits that are neither poll, ACK nor command (the other ACK bit)

    @property
    def control(self) -> int:
        return (POLL_BIT if self.poll else 0) | (self.ack_bit if self.ack else 0) | self.spare | self.command


def packet_body(dest: int, src: int, command: int, poll: bool, ack: bool, data: bytes = b"", *,
                ack_bit: int = ACK_BIT) -> bytes:
    """Unframed packet: header + data + CRC (little-endian). Raises ValueError on out-of-range fields.
    ``ack_bit``: the dialect's ACK bit (0x40 or 0x20, the two bits between poll and the command)."""
    for name, v, hi in (("dest", dest, 0xFF), ("src", src, 0xFF), ("command", command, COMMAND_MASK)):
        if not isinstance(v, int) or not 0 <= v <= hi:
            raise ValueError(f"NSP {name} {v!r} outside 0..{hi:#x}")
    if ack_bit not in ACK_BITS:
        raise ValueError(f"NSP ack_bit {ack_bit!r} is not one of {', '.join(hex(b) for b in ACK_BITS)}")
    control = (POLL_BIT if poll else 0) | (ack_bit if ack else 0) | command
    body = bytes((dest, src, control)) + bytes(data)
    return body + crc16(body).to_bytes(2, "little")


def encode_packet(dest: int, src: int, command: int, poll: bool = True, ack: bool = False,
                  data: bytes = b"", *, ack_bit: int = ACK_BIT) -> bytes:
    """NSP-001..003: a complete SLIP-framed packet, ``END + escaped(body + crc) + END``."""
    return _END_B + sliplib.encode(packet_body(dest, src, command, poll, ack, data, ack_bit=ack_bit)) + _END_B


def encode(pkt: Packet) -> bytes:
    return encode_packet(pkt.dest, pkt.src, pkt.command, pkt.poll, pkt.ack, pkt.data, ack_bit=pkt.ack_bit)


class NspDecoder:
    """NSP-005 streaming decoder: ``feed(bytes) -> list[Packet]``; never raises.

    Bytes before the first END are the tail of a frame whose start was missed: they are discarded
    (``garbage_bytes``) and decoding starts at that END. Every chunk between two ENDs is one frame
    candidate; an empty chunk (back-to-back ENDs, used as line fill) is ignored. A candidate is
    rejected as exactly one of ``slip_errors`` (ESC followed by anything but ESC_END/ESC_ESC, or a
    trailing ESC), ``short_frames`` (fewer than 5 bytes after unescaping), ``crc_errors`` or
    ``oversize_frames`` (no END within ``max_frame_bytes``; the decoder then resynchronizes on the
    next END). Rejected bytes add to ``garbage_bytes``. ``frames`` counts good packets.

    The limit is on the escaped frame (the bytes between two ENDs) and does not depend on how the
    stream is read: a frame longer than ``max_frame_bytes`` is dropped whether it arrives in one
    read or in many, with the same counters.

    ``ack_bit``: the dialect's ACK bit (``ACK_BITS``); the other of the two is kept in ``Packet.spare``.
    """

    COUNTERS = ("frames", "crc_errors", "short_frames", "slip_errors", "oversize_frames",
                "garbage_bytes", "internal_errors")

    def __init__(self, max_frame_bytes: int = 512, *, ack_bit: int = ACK_BIT) -> None:
        if ack_bit not in ACK_BITS:
            raise ValueError(f"NSP ack_bit {ack_bit!r} is not one of {', '.join(hex(b) for b in ACK_BITS)}")
        self.ack_bit = ack_bit
        self._spare_mask = 0xFF & ~(POLL_BIT | ack_bit | COMMAND_MASK)
        self.max_frame_bytes = int(max_frame_bytes)
        self.counters: dict[str, int] = {k: 0 for k in self.COUNTERS}
        self._buf = b""
        self._synced = False

    @property
    def bad_frames(self) -> int:
        c = self.counters
        return c["crc_errors"] + c["short_frames"] + c["slip_errors"] + c["oversize_frames"]

    def reset(self) -> None:
        """Forget a partial frame (counted as garbage) and wait for the next END."""
        self.counters["garbage_bytes"] += len(self._buf)
        self._buf = b""
        self._synced = False

    def feed(self, data: bytes) -> list[Packet]:
        out: list[Packet] = []
        try:
            self._feed(bytes(data), out)
        except Exception:  # noqa: BLE001 - a decoder on a control path must not raise
            # Nothing above is expected to raise; if it ever does, count it, drop the partial
            # frame and resynchronize rather than take the caller's loop down.
            self.counters["internal_errors"] += 1
            log.exception("NSP decoder internal error; resynchronizing")
            self._buf = b""
            self._synced = False
        return out

    def _feed(self, data: bytes, out: list[Packet]) -> None:
        parts = (self._buf + data).split(_END_B)
        self._buf = parts.pop()              # bytes after the last END: a frame still arriving
        c = self.counters
        for chunk in parts:
            if not self._synced:
                c["garbage_bytes"] += len(chunk)
                self._synced = True
                continue
            if len(chunk) > self.max_frame_bytes:
                c["oversize_frames"] += 1
                c["garbage_bytes"] += len(chunk)
            elif chunk:
                pkt = self._frame(chunk)
                if pkt is not None:
                    out.append(pkt)
        if len(self._buf) > self.max_frame_bytes:
            # a frame still arriving is already over the limit: drop it now (counted once; the rest
            # of it, up to the next END, is garbage, as before the first END)
            if self._synced:
                c["oversize_frames"] += 1
            c["garbage_bytes"] += len(self._buf)
            self._buf = b""
            self._synced = False

    def _frame(self, chunk: bytes) -> Packet | None:
        c = self.counters
        try:
            body = sliplib.decode(chunk)
        except sliplib.ProtocolError:
            c["slip_errors"] += 1
            c["garbage_bytes"] += len(chunk)
            return None
        if len(body) < MIN_PACKET_BYTES:
            c["short_frames"] += 1
            c["garbage_bytes"] += len(chunk)
            return None
        if crc16(body[:-2]) != int.from_bytes(body[-2:], "little"):
            c["crc_errors"] += 1
            c["garbage_bytes"] += len(chunk)
            return None
        c["frames"] += 1
        ctrl = body[2]
        return Packet(dest=body[0], src=body[1], command=ctrl & COMMAND_MASK,
                      poll=bool(ctrl & POLL_BIT), ack=bool(ctrl & self.ack_bit), data=bytes(body[3:-2]),
                      ack_bit=self.ack_bit, spare=ctrl & self._spare_mask)


# --------------------------------------------------------------------------------------------
# The protocol table (configs/nsp.yaml)
# --------------------------------------------------------------------------------------------

_STRUCT = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i", "f32": "f"}
_INT_RANGE = {"u8": (0, 0xFF), "i8": (-0x80, 0x7F), "u16": (0, 0xFFFF), "i16": (-0x8000, 0x7FFF),
              "u32": (0, 0xFFFFFFFF), "i32": (-0x80000000, 0x7FFFFFFF)}
TYPES = tuple(_STRUCT)

REQUIRED_COMMANDS = ("ping", "init", "read_telemetry", "write_mode", "read_errors", "clear_errors")
REQUIRED_MODES = ("idle", "torque")
REQUIRED_FIELDS = ("mode", "speed", "count")


@dataclass(frozen=True)
class NspAddresses:
    host: int = integer(ge=0, le=255, doc="host (bus master) address")
    wheel: int = integer(ge=0, le=255, doc="default wheel address")

    def validate(self, path: str) -> None:
        if self.host == self.wheel:
            raise ConfigError(f"{path}.wheel: must differ from host address {self.host:#04x}")


@dataclass(frozen=True)
class NspSetpoint:
    type: str = choice(*TYPES, doc="wire type of the write_mode setpoint")
    torque_nm_per_lsb: float = num(gt=0, ge=1e-12, le=1.0, doc="N-m per LSB in torque mode, 1 pN-m to 1 N-m "
                                                              "(never zero or subnormal: a setpoint / LSB "
                                                              "must not overflow)")
    speed_rad_s_per_lsb: float = num(gt=0, ge=1e-9, le=10.0, doc="rad/s per LSB in speed mode, 1e-9 to 10")


@dataclass(frozen=True)
class NspField:
    name: str = text(doc="field name")
    type: str = choice(*TYPES, doc="wire type")
    si_per_lsb: float = num(gt=0, ge=1e-12, le=1e6, doc="SI value of one LSB, 1e-12 to 1e6 (never zero or "
                                                        "subnormal: a value / LSB must not overflow)")
    unit: str = text(doc="SI unit after scaling")


def _codes(data: Any, path: str, hi: int, required: tuple[str, ...]) -> dict[str, int]:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: must be a mapping of name -> code")
    out: dict[str, int] = {}
    for k, v in data.items():
        if not isinstance(k, str):
            raise ConfigError(f"{path}.{key_text(k)}: name must be a string")
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= hi:
            raise ConfigError(f"{path}.{key_text(k)}: must be an integer 0..{hi}, got {short_repr(v)}")
        out[k] = v
    for r in required:
        if r not in out:
            raise ConfigError(f"{path}.{r}: missing")
    seen: dict[int, str] = {}
    for k, v in out.items():
        if v in seen:
            raise ConfigError(f"{path}.{key_text(k)}: code {v:#04x} already used by {key_text(seen[v])}")
        seen[v] = k
    return out


F32_MAX = 3.4028234663852886e38


def _pack_value(type_: str, raw: float) -> bytes:
    """Pack one value, rounding to the nearest integer and saturating at the type's range (f32:
    finite values beyond its range saturate too; inf and nan pass as themselves)."""
    fmt = "<" + _STRUCT[type_]
    if type_ == "f32":
        return struct.pack(fmt, min(max(raw, -F32_MAX), F32_MAX) if math.isfinite(raw) else raw)
    lo, hi = _INT_RANGE[type_]
    if not math.isfinite(raw):
        raw = 0.0 if math.isnan(raw) else (hi if raw > 0 else lo)
    return struct.pack(fmt, int(min(max(round(raw), lo), hi)))


def _f32_within(raw: float, lim: float) -> float:
    """``raw`` as the float32 nearest it that is not beyond ``+/-lim`` (float32 rounding of a large
    count can step past the limit: 3e10 is sent as 30000001024)."""
    f = np.float32(min(max(raw, -F32_MAX), F32_MAX))
    while abs(float(f)) > lim:
        f = np.nextafter(f, np.float32(0.0))
    return float(f)


@dataclass(frozen=True)
class NspTable:
    """The validated ``configs/nsp.yaml``: addresses, command/mode codes, setpoint and telemetry layout."""

    addresses: NspAddresses
    commands: dict
    modes: dict
    setpoint: NspSetpoint
    telemetry_fields: tuple
    torque_per_amp_nm_a: float
    errors: dict

    # -- loading ----------------------------------------------------------------------------
    @classmethod
    def from_mapping(cls, data: Any, source: str = "nsp") -> NspTable:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: top level must be a mapping")
        known = ("addresses", "commands", "modes", "setpoint", "telemetry", "errors")
        for k in data:
            if k not in known:
                raise ConfigError(f"{source}.{key_text(k)}: unknown section (known: {', '.join(known)})")
        for k in known:
            if k not in data:
                raise ConfigError(f"{source}.{k}: missing section")
        addresses = build_table(NspAddresses, data["addresses"], f"{source}.addresses")
        commands = _codes(data["commands"], f"{source}.commands", COMMAND_MASK, REQUIRED_COMMANDS)
        modes = _codes(data["modes"], f"{source}.modes", 0xFF, REQUIRED_MODES)
        setpoint = build_table(NspSetpoint, data["setpoint"], f"{source}.setpoint")
        errors = _codes(data["errors"], f"{source}.errors", 31, ())
        tel = data["telemetry"]
        tpath = f"{source}.telemetry"
        if not isinstance(tel, Mapping):
            raise ConfigError(f"{tpath}: must be a mapping")
        for k in tel:
            if k not in ("fields", "torque_per_amp_nm_a"):
                raise ConfigError(f"{tpath}.{key_text(k)}: unknown key (known: fields, torque_per_amp_nm_a)")
        if "fields" not in tel or not isinstance(tel["fields"], list) or not tel["fields"]:
            raise ConfigError(f"{tpath}.fields: must be a non-empty list of fields")
        flds = tuple(build_table(NspField, f, f"{tpath}.fields[{i}]") for i, f in enumerate(tel["fields"]))
        names = [f.name for f in flds]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise ConfigError(f"{tpath}.fields[{i}].name: duplicate field {short_repr(n)}")
        for r in REQUIRED_FIELDS:
            if r not in names:
                raise ConfigError(f"{tpath}.fields: missing required field {r!r}")
        if "torque_per_amp_nm_a" not in tel:
            raise ConfigError(f"{tpath}.torque_per_amp_nm_a: missing")
        kt = build_table(_Kt, {"torque_per_amp_nm_a": tel["torque_per_amp_nm_a"]}, tpath).torque_per_amp_nm_a
        return cls(addresses, commands, modes, setpoint, flds, kt, errors)

    @classmethod
    def load(cls, path: str | Path | None = None) -> NspTable:
        """Load ``configs/nsp.yaml`` (embedded) or the file at ``path``; raises ConfigError."""
        if path is None:
            txt, src = resources.files("rwdither.configs").joinpath("nsp.yaml").read_text(), "configs/nsp.yaml"
        else:
            p = Path(path)
            if not p.exists():
                raise ConfigError(f"{p}: no such NSP table")
            txt, src = read_text_file(p, "NSP table"), str(p)
        return cls.from_mapping(load_yaml_text(txt, src), "nsp")

    # -- codes ------------------------------------------------------------------------------
    def command(self, name: str) -> int:
        return self.commands[name]

    def command_name(self, code: int) -> str | None:
        for k, v in self.commands.items():
            if v == code:
                return k
        return None

    def mode(self, name: str) -> int:
        return self.modes[name]

    def mode_name(self, code: int) -> str | None:
        for k, v in self.modes.items():
            if v == code:
                return k
        return None

    def error_bit(self, name: str) -> int:
        return 1 << self.errors[name]

    # -- write_mode payload -------------------------------------------------------------------
    def setpoint_lsb(self, mode_name: str) -> float:
        if mode_name == "torque":
            return self.setpoint.torque_nm_per_lsb
        if mode_name == "speed":
            return self.setpoint.speed_rad_s_per_lsb
        return 1.0

    def pack_mode(self, mode_name: str, setpoint_si: float = 0.0, limit_si: float | None = None) -> bytes:
        """write_mode data: mode code + setpoint (N-m in torque mode, rad/s in speed mode).

        The setpoint is rounded to the nearest LSB and saturates at the wire type's range. With
        ``limit_si`` the encoded value is also held within ``+/-limit_si`` *after* rounding (the
        limit is floored to whole LSBs), so rounding can never put more than the limit on the wire.
        """
        lsb = self.setpoint_lsb(mode_name)
        raw = setpoint_si / lsb if math.isfinite(setpoint_si) else 0.0
        if limit_si is not None and not math.isnan(limit_si):
            lim = abs(limit_si) / lsb
            if math.isfinite(lim):        # an infinite limit is no limit: the wire type saturates
                lim = math.floor(lim)
                raw = round(min(max(raw, -lim), lim))
                if self.setpoint.type == "f32":
                    raw = _f32_within(raw, lim)
        return bytes((self.modes[mode_name],)) + _pack_value(self.setpoint.type, raw)

    def setpoint_range_si(self, mode_name: str) -> float:
        """Largest |setpoint| the wire type carries in ``mode_name`` (SI: N-m in torque mode)."""
        t = self.setpoint.type
        top = F32_MAX if t == "f32" else min(-_INT_RANGE[t][0], _INT_RANGE[t][1])
        return top * self.setpoint_lsb(mode_name)

    @property
    def mode_payload_bytes(self) -> int:
        return 1 + struct.calcsize("<" + _STRUCT[self.setpoint.type])

    def unpack_mode(self, data: bytes) -> tuple[str | None, float]:
        """write_mode data -> (mode name or None if unknown, setpoint in SI). Raises ValueError."""
        if len(data) != self.mode_payload_bytes:
            raise ValueError(f"write_mode data is {len(data)} bytes, expected {self.mode_payload_bytes}")
        name = self.mode_name(data[0])
        (raw,) = struct.unpack("<" + _STRUCT[self.setpoint.type], data[1:])
        return name, float(raw) * self.setpoint_lsb(name or "")

    # -- telemetry block ----------------------------------------------------------------------
    @property
    def telemetry_fmt(self) -> str:
        return "<" + "".join(_STRUCT[f.type] for f in self.telemetry_fields)

    @property
    def telemetry_bytes(self) -> int:
        return struct.calcsize(self.telemetry_fmt)

    def has_field(self, name: str) -> bool:
        return any(f.name == name for f in self.telemetry_fields)

    def pack_telemetry(self, values_si: Mapping[str, float]) -> bytes:
        """SI values (missing fields = 0) -> telemetry block, rounded and saturated per field."""
        return b"".join(_pack_value(f.type, float(values_si.get(f.name, 0.0)) / f.si_per_lsb)
                        for f in self.telemetry_fields)

    def unpack_telemetry(self, data: bytes) -> dict[str, float]:
        """Telemetry block -> SI values by field name (raw integers for code/flag fields). Raises ValueError."""
        if len(data) != self.telemetry_bytes:
            raise ValueError(f"telemetry block is {len(data)} bytes, expected {self.telemetry_bytes}")
        raw = struct.unpack(self.telemetry_fmt, data)
        out: dict[str, float] = {}
        for f, r in zip(self.telemetry_fields, raw, strict=False):
            out[f.name] = r if f.si_per_lsb == 1.0 and f.type != "f32" else r * f.si_per_lsb
        return out


@dataclass(frozen=True)
class _Kt:
    torque_per_amp_nm_a: float = num(ge=0, le=100.0, doc="N-m per A (at most 100); 0 = current not mapped to "
                                                          "torque")


def describe(pkt: Packet, table: NspTable | None = None) -> str:
    """One-line human description of a packet (for logs and test failure messages)."""
    name = table.command_name(pkt.command) if table else None
    kind = "req" if pkt.poll else ("ACK" if pkt.ack else "NACK")
    return (f"{pkt.src:#04x}->{pkt.dest:#04x} {name or hex(pkt.command)} {kind} "
            f"data={pkt.data.hex()}")


__all__ = ["crc16", "encode_packet", "encode", "packet_body", "Packet", "NspDecoder", "NspTable",
           "NspField", "NspSetpoint", "NspAddresses", "describe", "END", "ESC", "ESC_END", "ESC_ESC",
           "POLL_BIT", "ACK_BIT", "ACK_BITS", "COMMAND_MASK"]
