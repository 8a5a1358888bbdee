"""NewSpace Systems NRWA-T6 reaction wheel over NSP, after its Interface Control Document
(N2-A2a-DD0021 rev 10.02, 18 December 2023): the codec and ``NrwaT6Wheel``, a ``WheelBackend``.

Wire (docs/wheels.md, ``## nrwa-t6``; requirement ids T6-xxx in docs/requirements.md):

* RS-485 full duplex, 8N1 at 460.8 kbit/s (ICD Table 10-10); SLIP framing and the CCITT CRC
  (x^16 + x^12 + x^5 + 1, init 0xFFFF, bits LSB first, no final XOR; sent low byte first) over
  destination..data: the shared NSP pieces of ``drivers.nsp`` (ICD §11.1, §11.2.5).
* Message control (ICD Table 11-3): Poll bit 7, B bit 6, A bit 5 (set in a reply: ACK), command
  bits 0-4: ``drivers.nsp`` with ``ack_bit=0x20``. A reply echoes the telecommand's Poll and B bits
  (ICD §11.4, Table 12-27), so a reply is told from a request by its addresses, not by Poll.
* Commands (ICD Table 12-1): PING 0x00, PEEK 0x02, POKE 0x03, APPLICATION-TELEMETRY 0x07,
  APPLICATION-COMMAND 0x08, CLEAR-FAULT 0x09, CONFIGURE-PROTECTION 0x0A, TRIP-LCL 0x0B (INIT 0x01
  is not implemented by the wheel).
* Byte order (T6-002): the application payloads (APPLICATION-COMMAND, APPLICATION-TELEMETRY
  blocks, the CLEAR-FAULT and CONFIGURE-PROTECTION masks) are big-endian, as the ICD's examples
  show them (Table 12-26: CURRENT mode at 1000 mA is ``0x81 0F A0 00 00``, 1000 x 2^18 =
  0x0FA00000); the PEEK/POKE data words and the CRC are little-endian (ICD §11's general rule).
  docs/wheels.md says where the sources disagree.
* Fixed point (ICD §11, the AMD convention: Qm.n has m + n bits in all, signed; UQ unsigned):
  torque setpoint Q10.22 mN-m, speed setpoint Q14.18 rpm, current setpoint Q14.18 mA, measured
  speed Q24.8 rpm, measured current Q20.12 mA, current target Q14.2 mA, uptime UQ30.2 s.

Driver (T6-010..016): boot = PING (the 5-byte device information: anything else is another
dialect, refused in one line), STANDARD telemetry, CLEAR-FAULT of what was latched before this
session (logged), CONFIGURE-PROTECTION 0 (every protection enabled), PEEK of the motor Kt
parameter, CURRENT mode at 0 mA. The driver commands motor torque as CURRENT (torque / Kt): the
wheel's TORQUE mode closes a loop on the acceleration it estimates from the Hall sensors, which
would fight the flight code's friction compensation at the zero crossing (docs/wheels.md). Each
poll: APPLICATION-COMMAND (CURRENT, the torque clamped to ``torque_limit_nm`` before it is divided
by Kt, electronics dither at the poll's own time), DIAGNOSTIC-GENERAL every
``DIAG_PERIOD_S`` (its uptime is the only freshness the wheel reports: the STANDARD block has no
sample counter), STANDARD telemetry. The measured speed is kept as ``drive_rate_rad_s`` and
re-quantized to the configured tachometer word for the flight code. A fault-register bit in
``TRIP_FAULTS`` latches the driver's fault ``wheel_fault`` (IDLE every poll); the driver
never clears the wheel's faults on its own during a session: ``clear_fault()`` (the operator's
clear) sends CLEAR-FAULT for the bits latched. No byte for ``silent_timeout_s`` -> ``silent``,
``max_consecutive_errors`` failed polls -> ``errors`` (``port_lost`` on I/O errors), as the
rwdither-nsp driver.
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

from rwdither.drivers.base import DriverError
from rwdither.drivers.nsp import NspDecoder, Packet, encode_packet
from rwdither.drivers.nsp_wheel import BITS_PER_BYTE, NspTransport, SerialWheelCycle, SerialWheelParams
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, integer, text
from rwdither.fsw.interfaces import SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# The dialect (ICD sections named beside each)
# --------------------------------------------------------------------------------------------
BAUDRATE = 460800                 # Table 10-10: nominal 460.8 kbps (455.623 - 465.688 permissible)
HOST_ADDRESS = 0x11               # §11.2.2: by convention the primary computer
DEFAULT_ADDRESS = 0x01            # Table 11-2: the first recommended address (ADDR2 = 1)
REDUNDANT_OFFSET = 0x80           # §11.2.1: the redundant port's address is offset by 0x80
A_BIT = 0x20                      # Table 11-3: "A" (ACK) bit
B_BIT = 0x40                      # Table 11-3: "B" bit (ignored by the wheel, echoed in replies)
MAX_DATA_BYTES = 260              # §11.3: no more than 260 bytes of data

COMMANDS = {"ping": 0x00, "peek": 0x02, "poke": 0x03, "application_telemetry": 0x07,
            "application_command": 0x08, "clear_fault": 0x09, "configure_protection": 0x0A,
            "trip_lcl": 0x0B}                                      # Table 12-1 (implemented ones)
COMMAND_NAMES = {v: k for k, v in COMMANDS.items()}

MODES = {"idle": 0x00, "current": 0x01, "speed": 0x02, "torque": 0x04, "pwm": 0x08}   # Table 12-25
MODE_NAMES = {v: k for k, v in MODES.items()}
MODE_ID_MASK = 0x0F               # Table 12-24: bits 0-3 the WDE control-mode identifier
DEBUG_BIT = 0x80                  # Table 12-24: bit 7 debug enable (0 for nominal operation)

# APPLICATION-TELEMETRY block identifiers and reply sizes (Table 12-11)
BLOCKS = {"standard": (0x00, 25), "temperatures": (0x01, 8), "voltages": (0x02, 24), "currents": (0x03, 24),
          "diagnostic_general": (0x04, 20), "diagnostic_edac": (0x05, 20), "diagnostic_scia": (0x06, 16),
          "diagnostic_scib": (0x07, 16)}
BLOCK_SIZES = {ident: size for ident, size in BLOCKS.values()}

PING_REPLY_BYTES = 5              # Table 12-3: device type, serial number, firmware major, minor, patch

# Table 12-14: status register (the bits the driver reads)
STATUS_BITS = {0: "RAM boot state", 1: "motor drive fault", 2: "motor drive OTW", 3: "overvoltage limited",
               4: "overspeed limited", 5: "overpower limited", 6: "current limited", 7: "PWM limited",
               8: "motor direction", 9: "drive state", 10: "drive polarity", 11: "braking dynamic load active",
               12: "speed timeout", 16: "Hall sensor invalid state", 17: "overspeed-fault protection disabled",
               18: "overspeed-limit protection disabled", 19: "overcurrent-limit protection disabled",
               20: "EDAC scrub disabled", 21: "braking overvoltage-load disabled"}
PROTECTION_DISABLED_MASK = 0x1F << 17

# Table 12-15: fault register (latching until CLEAR-FAULT)
FAULT_BITS = {0: "motor drive fault", 1: "motor drive OTW", 2: "Hall sensor invalid state",
              3: "Hall sensor invalid transition", 4: "overvoltage fault", 5: "overspeed fault",
              6: "overspeed limited", 7: "overpower limited", 8: "current limited", 9: "EDAC SEU error",
              10: "port A UART frame error", 11: "port A SLIP frame error", 12: "port A CRC error",
              13: "port B UART frame error", 14: "port B SLIP frame error", 15: "port B CRC error",
              16: "PGOOD 1V5 fault", 17: "PGOOD 3V3 fault", 18: "PGOOD 5VA fault", 19: "PGOOD 3V3M fault",
              20: "PGOOD 5VD fault", 21: "PGOOD 3V3I fault", 22: "PGOOD 12V fault"}
# the bits that stop the wheel or say its electronics failed: the driver latches its fault on them;
# the others (limits reached, temperature warning, link errors) are logged and counted
TRIP_FAULTS = sum(1 << b for b in (0, 2, 3, 4, 5, 9, 16, 17, 18, 19, 20, 21, 22))

# Table 12-29: CONFIGURE-PROTECTION disable bits (1 = disabled)
PROTECTIONS = {0: "overspeed-fault", 1: "overspeed-limit", 2: "overcurrent-limit", 3: "EDAC scrub",
               4: "braking overvoltage-load"}

# Table 12-7: the initialized parameters the driver reads (PEEK/POKE word addresses)
PEEK_KT = 0x1C                    # torque controller motor Kt parameter, Q24.8 mA/mN-m


@dataclass(frozen=True)
class QFormat:
    """A fixed-point word: ``int_bits + frac_bits`` bits in all (the AMD convention), signed or not."""

    name: str
    int_bits: int
    frac_bits: int
    signed: bool

    @property
    def bits(self) -> int:
        return self.int_bits + self.frac_bits

    @property
    def lsb(self) -> float:
        return 2.0 ** -self.frac_bits

    @property
    def raw_range(self) -> tuple[int, int]:
        return (-(1 << (self.bits - 1)), (1 << (self.bits - 1)) - 1) if self.signed else (0, (1 << self.bits) - 1)

    def to_raw(self, value: float) -> int:
        """Nearest code, saturating at the word's range (NaN -> 0, infinities saturate)."""
        lo, hi = self.raw_range
        if value != value:
            return 0
        scaled = value * (1 << self.frac_bits)
        if math.isinf(scaled):                  # an infinity, or a finite value beyond any word
            return hi if scaled > 0 else lo
        return int(min(max(round(scaled), lo), hi))

    def from_raw(self, raw: int) -> float:
        return raw / float(1 << self.frac_bits)


Q10_22 = QFormat("Q10.22", 10, 22, True)     # torque setpoint, mN-m
Q14_18 = QFormat("Q14.18", 14, 18, True)     # speed (rpm) and current (mA) setpoints
Q14_2 = QFormat("Q14.2", 14, 2, True)        # current control target, mA
Q20_12 = QFormat("Q20.12", 20, 12, True)     # measured current, mA
Q24_8 = QFormat("Q24.8", 24, 8, True)        # measured speed (rpm); Kt parameter (mA/mN-m)
UQ30_2 = QFormat("UQ30.2", 30, 2, False)     # uptime, s

RPM = 2.0 * math.pi / 60.0                   # rad/s per rpm

# a setpoint's SI value -> the unit on the wire, and its format (Table 12-23)
_SETPOINT = {"torque": (Q10_22, 1e3), "speed": (Q14_18, 1.0 / RPM), "current": (Q14_18, 1e3)}

_STANDARD = struct.Struct(">IIBihhii")       # Table 12-13, 25 bytes
_DIAG_GENERAL = struct.Struct(">IIIII")      # Table 12-19, 20 bytes
assert _STANDARD.size == BLOCK_SIZES[0] and _DIAG_GENERAL.size == BLOCK_SIZES[4]


class T6ProtocolError(DriverError, ValueError):
    """A payload that is not what the ICD lays out (length, mode code): counted by the driver."""


def bit_names(word: int, names: Mapping[int, str]) -> str:
    """``word``'s set bits by name (bits without one as ``bit N``), or ``none``."""
    out = [names.get(b, f"bit {b}") for b in range(32) if word >> b & 1]
    return ", ".join(out) or "none"


# --------------------------------------------------------------------------------------------
# payloads
# --------------------------------------------------------------------------------------------
def encode(dest: int, command: str, data: bytes = b"", *, src: int = HOST_ADDRESS, poll: bool = True,
           ack: bool = False) -> bytes:
    """A SLIP-framed NRWA-T6 message (a telecommand by default)."""
    return encode_packet(dest, src, COMMANDS[command], poll, ack, data, ack_bit=A_BIT)


def decoder() -> NspDecoder:
    return NspDecoder(max_frame_bytes=2 * (3 + MAX_DATA_BYTES + 2), ack_bit=A_BIT)


def setpoint_range_si(mode: str) -> float:
    """Largest |setpoint| the mode's word carries, SI (N-m, rad/s, A)."""
    q, scale = _SETPOINT[mode]
    return q.from_raw(q.raw_range[1]) / scale


def setpoint_lsb_si(mode: str) -> float:
    q, scale = _SETPOINT[mode]
    return q.lsb / scale


def pack_command(mode: str, setpoint_si: float = 0.0, limit_si: float | None = None) -> bytes:
    """APPLICATION-COMMAND data (Table 12-23): control-mode register + 32-bit setpoint, big-endian.

    SI in (torque N-m, speed rad/s, current A); rounded to the nearest LSB and saturated at the
    word's range; with ``limit_si`` held within +/- that limit after rounding (floored to whole
    LSBs), so rounding never puts more than the limit on the wire. IDLE carries 0.
    """
    if mode not in MODES or mode == "pwm":
        raise ValueError(f"NRWA-T6 mode {mode!r}: not one the driver commands (idle, current, speed, torque)")
    raw = 0
    if mode != "idle":
        q, scale = _SETPOINT[mode]
        raw = q.to_raw(setpoint_si * scale if math.isfinite(setpoint_si) else 0.0)
        if limit_si is not None and not math.isnan(limit_si):
            lim = abs(limit_si) * scale * (1 << q.frac_bits)
            if math.isfinite(lim):
                lim_i = int(math.floor(lim))
                raw = min(max(raw, -lim_i), lim_i)
    return bytes((MODES[mode],)) + struct.pack(">i", raw)


def unpack_command(data: bytes) -> tuple[str | None, float, bool]:
    """APPLICATION-COMMAND data -> (mode name or None for an undefined code, setpoint SI, debug bit).
    Raises ``T6ProtocolError`` unless 5 bytes. An undefined identifier is IDLE to the wheel (Table 12-25)."""
    if len(data) != 5:
        raise T6ProtocolError(f"APPLICATION-COMMAND data is {len(data)} bytes, expected 5")
    ident = data[0] & MODE_ID_MASK
    mode = MODE_NAMES.get(ident)
    (raw,) = struct.unpack(">i", bytes(data[1:]))
    if mode in _SETPOINT:
        q, scale = _SETPOINT[mode]
        return mode, q.from_raw(raw) / scale, bool(data[0] & DEBUG_BIT)
    return mode, float(raw) if mode == "pwm" else 0.0, bool(data[0] & DEBUG_BIT)


@dataclass(frozen=True)
class Standard:
    """The STANDARD telemetry block (Table 12-13) in SI."""

    status: int
    faults: int
    mode_code: int
    setpoint_raw: int
    pwm_duty: int
    current_target_a: float
    current_a: float
    speed_rad_s: float

    @property
    def mode(self) -> str | None:
        return MODE_NAMES.get(self.mode_code & MODE_ID_MASK)

    @property
    def setpoint_si(self) -> float:
        m = self.mode
        if m in _SETPOINT:
            q, scale = _SETPOINT[m]
            return q.from_raw(self.setpoint_raw) / scale
        return float(self.setpoint_raw)


def unpack_standard(data: bytes) -> Standard:
    """STANDARD block (25 bytes, big-endian) -> ``Standard``; ``T6ProtocolError`` on another length."""
    if len(data) != _STANDARD.size:
        raise T6ProtocolError(f"STANDARD telemetry is {len(data)} bytes, expected {_STANDARD.size}")
    st, fa, mode, sp, pwm, tgt, cur, spd = _STANDARD.unpack(bytes(data))
    return Standard(st, fa, mode, sp, pwm, Q14_2.from_raw(tgt) / 1e3, Q20_12.from_raw(cur) / 1e3,
                    Q24_8.from_raw(spd) * RPM)


def pack_standard(s: Standard) -> bytes:
    """``Standard`` -> its 25 bytes (values rounded and saturated to their words)."""
    return _STANDARD.pack(s.status & 0xFFFFFFFF, s.faults & 0xFFFFFFFF, s.mode_code & 0xFF,
                          min(max(int(s.setpoint_raw), -(1 << 31)), (1 << 31) - 1),
                          min(max(int(s.pwm_duty), -(1 << 15)), (1 << 15) - 1),
                          Q14_2.to_raw(s.current_target_a * 1e3), Q20_12.to_raw(s.current_a * 1e3),
                          Q24_8.to_raw(s.speed_rad_s / RPM))


def unpack_diag_general(data: bytes) -> dict[str, float]:
    """DIAGNOSTIC-GENERAL block (20 bytes, Table 12-19) -> uptime_s and the four counts."""
    if len(data) != _DIAG_GENERAL.size:
        raise T6ProtocolError(f"DIAGNOSTIC-GENERAL telemetry is {len(data)} bytes, expected {_DIAG_GENERAL.size}")
    up, revs, hall, drive, ot = _DIAG_GENERAL.unpack(bytes(data))
    return {"uptime_s": UQ30_2.from_raw(up), "revolutions": revs, "hall_invalid_transitions": hall,
            "drive_faults": drive, "drive_overtemperatures": ot}


def pack_mask(mask: int) -> bytes:
    """CLEAR-FAULT / CONFIGURE-PROTECTION data: a 32-bit mask, big-endian (Tables 12-28, 12-30)."""
    return struct.pack(">I", mask & 0xFFFFFFFF)


def unpack_mask(data: bytes) -> int:
    if len(data) != 4:
        raise T6ProtocolError(f"mask is {len(data)} bytes, expected 4")
    return struct.unpack(">I", bytes(data))[0]


def pack_peek(address: int) -> bytes:
    return bytes((address & 0xFF,))


def pack_poke(address: int, word: int) -> bytes:
    """POKE data (Table 12-9): address + the 32-bit word, little-endian."""
    return bytes((address & 0xFF,)) + struct.pack("<I", word & 0xFFFFFFFF)


def unpack_word(data: bytes) -> int:
    """A PEEK reply's data word (Table 12-6), little-endian."""
    if len(data) != 4:
        raise T6ProtocolError(f"PEEK reply is {len(data)} bytes, expected 4")
    return struct.unpack("<I", bytes(data))[0]


def describe(pkt: Packet) -> str:
    """One line about a decoded message (logs and test messages)."""
    kind = "ACK" if pkt.ack else ("req" if pkt.poll and pkt.src == HOST_ADDRESS else "NACK")
    name = COMMAND_NAMES.get(pkt.command, hex(pkt.command))
    return f"{pkt.src:#04x}->{pkt.dest:#04x} {name} {kind} data={pkt.data.hex()}"


# --------------------------------------------------------------------------------------------
# parameters and bus budget
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class NrwaT6Params(SerialWheelParams):
    """``SerialWheelParams`` with an NRWA-T6's defaults: profile nrwa-t6, 460800 baud, address 0x01."""

    profile: str = text(doc="the wheel product on the line (nrwa-t6)", default="nrwa-t6")
    baudrate: int = integer(ge=1200, le=4_000_000, doc="UART rate, 8N1 (the wheel's: 460800)", default=BAUDRATE)
    address: int = integer(ge=0, le=255, doc="NSP address of this wheel (the ADDR pins)", default=DEFAULT_ADDRESS)


def params(section: Mapping[str, Any], path: str = "serial_wheel") -> SerialWheelParams:
    """The ``serial_wheel`` section for an NRWA-T6: 460800 baud and address 0x01 unless given; the
    address must be one the harness pins can set (0x00-0x07, or 0x80-0x87 on the redundant port)
    (the torque limit is checked against the current word at boot, once the wheel's Kt is known)."""
    if not isinstance(section, Mapping):
        raise ConfigError(f"{path}: must be a mapping")
    p = NrwaT6Params.from_mapping(section, path)
    if p.address & ~(REDUNDANT_OFFSET | 0x07):
        raise ConfigError(f"{path}.address: {p.address:#04x} is no NRWA-T6 address (the ADDR pins set 0x00-0x07, "
                          f"the redundant port 0x80-0x87)")
    return p


def _framed(content: int, worst_case: bool) -> int:
    return (2 * content if worst_case else content) + 2


def exchanges() -> dict[str, tuple[int, int]]:
    """(request, reply) content bytes (header + data + CRC) of each exchange a poll makes."""
    return {"application_command": (3 + 5 + 2, 3 + 1 + 2),
            "standard": (3 + 1 + 2, 3 + BLOCK_SIZES[0] + 2),
            "diagnostic_general": (3 + 1 + 2, 3 + BLOCK_SIZES[4] + 2)}


def bus_budget(baudrate: int = BAUDRATE, *, worst_case: bool = False, with_diag: bool = True,
               turnaround_s: float = 0.0) -> dict[str, float]:
    """Bytes and wire time of one poll: APPLICATION-COMMAND + STANDARD (+ DIAGNOSTIC-GENERAL),
    both directions, SLIP framed (``worst_case``: every content byte escaped), 8N1."""
    ex = exchanges()
    names = ["application_command", "standard"] + (["diagnostic_general"] if with_diag else [])
    req = sum(_framed(ex[n][0], worst_case) for n in names)
    rep = sum(_framed(ex[n][1], worst_case) for n in names)
    t = (req + rep) * BITS_PER_BYTE / baudrate + len(names) * turnaround_s
    return {"request_bytes": req, "reply_bytes": rep, "total_bytes": req + rep, "poll_time_s": t,
            "max_poll_hz": 1.0 / t}


# --------------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------------
DIAG_PERIOD_S = 0.1               # DIAGNOSTIC-GENERAL (uptime) at most this often
STALE_AFTER_S = 0.6               # uptime (0.25 s LSB) unchanged this long: the telemetry is stale

_FAIL_STATUS = {"timeout": SampleStatus.TIMEOUT, "io": SampleStatus.TIMEOUT, "nack": SampleStatus.ERROR,
                "crc": SampleStatus.ERROR, "payload": SampleStatus.ERROR, "stale": SampleStatus.STALE}

COUNTERS = ("polls", "poll_slips", "requests", "replies", "acks", "nacks", "timeouts", "late_replies",
            "stale_telemetry", "bad_payloads", "io_errors", "torque_clamps", "nonfinite_commands",
            "commands", "faults", "mode_mismatches", "device_error_reports", "internal_errors",
            "wheel_faults", "fault_clears", "boot_faults_cleared",
            "frames", "crc_errors", "short_frames", "slip_errors", "oversize_frames", "garbage_bytes")


class NrwaT6Wheel(SerialWheelCycle):
    """NRWA-T6 backend (``WheelBackend``): ``_open`` boots the wheel, ``_cycle`` is one poll,
    ``_close`` commands 0 mA then IDLE and closes the port. ``transport``: a byte link to use
    instead of opening ``params.port`` (lockstep: ``sim.nrwa_t6_device.NrwaT6Device.loopback``)."""

    def __init__(self, p: SerialWheelParams, tach_format: TachFormat, clock: Clock, threaded: bool = True,
                 transport: NspTransport | None = None) -> None:
        self.params = p
        self.tach_format = tach_format
        self.device_name = f"nrwa-t6-{p.address:#04x}"
        self.counters: dict[str, int] = {k: 0 for k in COUNTERS}
        super().__init__(clock, 1.0 / p.poll_hz, threaded=threaded)
        self.decoder = decoder()
        self.telemetry: dict[str, float] | None = None     # latest fresh STANDARD, SI ("speed" rad/s)
        self.standard: Standard | None = None
        self.drive_rate_rad_s = 0.0                         # the wheel's own speed, before the tach word
        self.device_info: bytes | None = None               # PING: type, serial, firmware major/minor/patch
        self.kt_nm_per_a = 0.0                              # from the Kt parameter (0: not read)
        self.last_setpoint_nm = 0.0
        self.latched_faults = 0                             # trip bits that latched ``wheel_fault``
        self.fault_detail: str | None = None
        self.max_lag_s = 0.0
        self._transport = transport
        self._own_transport = transport is None
        self._cmd: WheelCommand | None = None
        self._fault: str | None = None
        self._tach = TachSample(0.0, 0, 0, 0, SampleStatus.TIMEOUT)
        self._torque: TorqueSample | None = None
        self._seq = 0
        self._faults_seen = 0
        self._uptime: float | None = None
        self._uptime_changed_s = 0.0
        self._last_diag_s = -math.inf
        self._consecutive = 0
        self._heard_in_run = False
        self._last_rx_s = 0.0
        self._lock = threading.Lock()

    # -- WheelBackend -----------------------------------------------------------------------
    def _where(self) -> str:
        return f"NRWA-T6 {self.params.address:#04x} on {self.params.port}"

    def _opened(self) -> None:
        log.info("%s: CURRENT mode", self._where())

    def _boot(self) -> None:
        timeout_s = max(10.0 * self.params.reply_timeout_s, 0.1)

        def step(name: str, data: bytes = b"", tries: int = 1) -> Packet:
            outcome, pkt = "timeout", None
            for _ in range(tries):
                outcome, pkt = self._transact(name, data, timeout_s)
                if outcome == "ok":
                    return pkt
                if pkt is not None:
                    break                       # an answer, but not an ACK: no second try
            if pkt is not None:
                raise DriverError(f"{self._where()}: {name} {self._foreign(pkt)}")
            hint = " (wrong port, address pins or baud rate?)" if name == "ping" else ""
            raise DriverError(f"{self._where()}: {name} failed ({outcome}){hint}")

        ping = step("ping", tries=3)
        if len(ping.data) != PING_REPLY_BYTES:
            raise DriverError(f"{self._where()}: answers in another dialect: its PING reply is {len(ping.data)} bytes "
                              f"({_text(ping.data)}), not the NRWA-T6's 5 bytes of device information")
        self.device_info = ping.data
        log.info("%s: device type %d, serial %d, firmware %d.%d.%d", self._where(), *ping.data)
        std = step("application_telemetry", bytes((BLOCKS["standard"][0],)))
        try:
            s = unpack_standard(std.data)
        except T6ProtocolError as e:
            raise DriverError(f"{self._where()}: answers in another dialect: {e} (ICD Table 12-13)") from None
        if s.faults:
            log.warning("%s: faults latched before this session, cleared: %s", self._where(),
                        bit_names(s.faults, FAULT_BITS))
            step("clear_fault", pack_mask(s.faults))
            self.counters["boot_faults_cleared"] += 1
        step("configure_protection", pack_mask(0))
        outcome, kt = self._transact("peek", pack_peek(PEEK_KT), timeout_s)
        self.kt_nm_per_a = 0.0
        if outcome == "ok" and kt is not None:
            try:
                mA_per_mNm = Q24_8.from_raw(unpack_word(kt.data))
                self.kt_nm_per_a = 1.0 / mA_per_mNm if mA_per_mNm > 0 else 0.0
            except T6ProtocolError:
                self.counters["bad_payloads"] += 1
        if self.kt_nm_per_a == 0.0:
            raise DriverError(f"{self._where()}: no motor Kt parameter (PEEK {PEEK_KT:#04x}: {outcome}): the driver "
                              f"commands torque as current and needs it")
        top = setpoint_range_si("current") * self.kt_nm_per_a
        if self.params.torque_limit_nm > top:
            raise DriverError(f"{self._where()}: serial_wheel.torque_limit_nm {self.params.torque_limit_nm:g} N-m is "
                              f"beyond the current word (Q14.18 mA: {top:.4g} N-m at Kt {self.kt_nm_per_a:.4g} N-m/A)")
        step("application_command", pack_command("current", 0.0))
        self._faults_seen = 0
        self._uptime = None

    def _foreign(self, pkt: Packet) -> str:
        """Why a reply at boot is not an NRWA-T6 ACK, in a few words."""
        if not pkt.ack and pkt.spare & B_BIT:
            return (f"answered in another dialect: its reply has the ACK in bit 6 (B, 0x40), the NRWA-T6 in bit 5 "
                    f"(A, 0x20) (an rwdither-nsp wheel?; data {_text(pkt.data)})")
        if not pkt.ack and pkt.data:
            return f"answered in another dialect: a NACK carrying {len(pkt.data)} bytes ({_text(pkt.data)})"
        return ("NACKed (the wheel does not take the NRWA-T6's telecommand: another dialect, e.g. Sinclair NSP?)"
                if pkt.command == COMMANDS["application_command"] or pkt.command == COMMANDS["application_telemetry"]
                else "NACKed")

    def _close(self) -> None:
        if self._transport is not None:
            for mode in ("current", "idle"):
                try:
                    self._transact("application_command", pack_command(mode, 0.0))
                except Exception:  # noqa: BLE001 - stop() runs in finally blocks
                    self.counters["internal_errors"] += 1
                    log.exception("NRWA-T6 stop: %s 0 failed", mode)
            self.last_setpoint_nm = 0.0
        self._close_transport()
        self.counters["poll_slips"] = self.counters["overruns"]

    def read_drive_torque(self) -> TorqueSample | None:
        """Measured current x Kt (the wheel's Kt parameter, read at boot)."""
        return self._torque if self.kt_nm_per_a > 0 else None

    def clear_fault(self) -> None:
        """The operator's clear: CLEAR-FAULT for the latched bits (if the wheel faulted), then resume."""
        if self._fault == "wheel_fault" and self.latched_faults:
            out, _ = self._transact("clear_fault", pack_mask(self.latched_faults))
            if out != "ok":
                log.error("%s: CLEAR-FAULT failed (%s): fault kept", self._where(), out)
                return
            self.counters["fault_clears"] += 1
        self.latched_faults = 0
        self._faults_seen = 0
        self._fault = None
        self.fault_detail = None
        self._consecutive = 0
        self._heard_in_run = False
        self._last_rx_s = self.clock.now_s()
        self._uptime = None

    # -- cycle -------------------------------------------------------------------------------
    def _cycle_inner(self, t_s: float) -> None:
        self.counters["polls"] += 1
        rx_before = self._rx_marker()
        failure: str | None = None
        kt = self.kt_nm_per_a
        mode = "current" if self._fault is None and kt > 0 else "idle"      # (kt: read at boot)
        tq = self.setpoint_nm(t_s) if mode == "current" else 0.0
        kt = kt if kt > 0 else 1.0
        out, pkt = self._transact("application_command",
                                  pack_command(mode, tq / kt, self.params.torque_limit_nm / kt))
        self.last_setpoint_nm = tq
        if out == "ok" and pkt is not None and len(pkt.data) == 1 and pkt.data[0] & MODE_ID_MASK != MODES[mode]:
            self.counters["mode_mismatches"] += 1
        if out != "ok":
            failure = out
        if t_s - self._last_diag_s >= DIAG_PERIOD_S - 1e-9:
            self._last_diag_s = t_s
            dout, dpkt = self._transact("application_telemetry", bytes((BLOCKS["diagnostic_general"][0],)))
            if dout == "ok":
                dout = self._take_diag(dpkt, t_s)
            failure = failure or (dout if dout != "ok" else None)
        out, pkt = self._transact("application_telemetry", bytes((BLOCKS["standard"][0],)))
        if out == "ok":
            out = self._take_standard(pkt, t_s)
        if out != "ok":
            failure = failure or out
            if out != "stale":
                self._tach = TachSample(self._tach.t_s, self._tach.counts, self._tach.sign, self._seq,
                                        _FAIL_STATUS[out])
        heard = self._rx_marker() != rx_before
        if heard:
            self._last_rx_s = t_s
        self._supervise(t_s, failure, heard)

    def _take_diag(self, pkt: Packet, t_s: float) -> str:
        try:
            up = unpack_diag_general(pkt.data)["uptime_s"]
        except T6ProtocolError as e:
            self.counters["bad_payloads"] += 1
            log.debug("NRWA-T6: %s", e)
            return "payload"
        if self._uptime is None or up != self._uptime:
            self._uptime = up
            self._uptime_changed_s = t_s
        return "ok"

    def _take_standard(self, pkt: Packet, t_s: float) -> str:
        try:
            s = unpack_standard(pkt.data)
        except T6ProtocolError as e:
            self.counters["bad_payloads"] += 1
            log.debug("NRWA-T6: %s", e)
            return "payload"
        self._check_faults(s.faults, t_s)
        if self._uptime is not None and t_s - self._uptime_changed_s > STALE_AFTER_S:
            self.counters["stale_telemetry"] += 1
            self._tach = TachSample(self._tach.t_s, self._tach.counts, self._tach.sign, self._seq, SampleStatus.STALE)
            return "stale"
        self._seq += 1
        self.standard = s
        self.drive_rate_rad_s = s.speed_rad_s
        self.telemetry = {"speed": s.speed_rad_s, "current": s.current_a, "mode": s.mode_code,
                          "status": s.status, "faults": s.faults, "setpoint": s.setpoint_si}
        counts, sign = self.tach_format.encode(s.speed_rad_s)
        self._tach = TachSample(t_s, counts, sign, self._seq, SampleStatus.OK)
        if self.kt_nm_per_a > 0:
            self._torque = TorqueSample(t_s, s.current_a * self.kt_nm_per_a, self._seq, SampleStatus.OK)
        if s.mode_code & MODE_ID_MASK != MODES["idle" if self._fault else "current"]:
            self.counters["mode_mismatches"] += 1
        return "ok"

    def _check_faults(self, faults: int, t_s: float) -> None:
        """A new fault-register bit is logged; a trip bit latches ``wheel_fault`` (T6-013)."""
        new = faults & ~self._faults_seen
        self._faults_seen = faults
        if new:
            self.counters["device_error_reports"] += 1
            log.warning("%s reports faults: %s", self._where(), bit_names(new, FAULT_BITS))
        trip = faults & TRIP_FAULTS
        if trip and self._fault is None:
            self.latched_faults = trip
            self.counters["wheel_faults"] += 1
            self._trip("wheel_fault", bit_names(trip, FAULT_BITS), t_s)

    def _trip(self, reason: str, detail: str, t_s: float) -> None:
        self._fault = reason
        self.fault_detail = detail
        self.counters["faults"] += 1
        log.error("%s fault %s (%s) at t=%.3f s: commanding IDLE", self._where(), reason, detail, t_s)
        self.last_setpoint_nm = 0.0
        self._transact("application_command", pack_command("idle"))

    # -- one exchange ------------------------------------------------------------------------
    def _transact(self, name: str, data: bytes = b"", timeout_s: float | None = None) -> tuple[str, Packet | None]:
        """One telecommand with Poll set and its reply: (outcome, reply). outcome: ok, nack, timeout,
        crc, io. Never raises (transport errors are counted in ``io_errors``)."""
        tr = self._transport
        if tr is None:
            return "io", None
        try:
            out = self._exchange(tr, name, data, self.params.reply_timeout_s if timeout_s is None else timeout_s)
        except Exception as e:  # noqa: BLE001 - SerialException, OSError, ...
            self.counters["io_errors"] += 1
            log.warning("%s %s: I/O error: %r", self._where(), name, e)
            out = ("io", None)
        for k, v in self.decoder.counters.items():
            if k in self.counters:
                self.counters[k] = v
        return out

    def _exchange(self, tr: NspTransport, name: str, data: bytes, timeout_s: float) -> tuple[str, Packet | None]:
        code = COMMANDS[name]
        stale = tr.drain() if hasattr(tr, "drain") else b""
        if stale:
            self._match(self.decoder.feed(stale), None)
        tr.write(encode(self.params.address, name, data))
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
                    self.counters["nacks"] += 1
                    return "nack", reply
                if self.decoder.bad_frames != bad0:
                    return "crc", None
            elif not tr.realtime or time.monotonic() >= deadline:
                self.counters["timeouts"] += 1
                return "timeout", None

    def _match(self, pkts: list[Packet], code: int | None) -> Packet | None:
        """The reply to telecommand ``code``: from the wheel to this host, same command (Poll echoed or not)."""
        reply = None
        for p in pkts:
            if (reply is None and code is not None and p.command == code and p.src == self.params.address
                    and p.dest == HOST_ADDRESS):
                reply = p
            else:
                self.counters["late_replies"] += 1
        return reply


def _text(data: bytes) -> str:
    """A reply's data for a message: printable ASCII as text, else hex (at most 32 bytes)."""
    d = bytes(data[:32])
    if d and all(32 <= b < 127 for b in d):
        return repr(d.decode("ascii")) + ("..." if len(data) > 32 else "")
    return (d.hex(" ") or "empty") + (" ..." if len(data) > 32 else "")


__all__ = ["NrwaT6Wheel", "QFormat", "Standard", "T6ProtocolError", "bus_budget", "pack_command", "unpack_command",
           "unpack_standard", "pack_standard", "unpack_diag_general", "pack_mask", "unpack_mask", "pack_peek",
           "pack_poke", "unpack_word", "params", "NrwaT6Params", "encode", "decoder", "COMMANDS", "MODES", "BLOCKS",
           "FAULT_BITS", "STATUS_BITS", "TRIP_FAULTS", "A_BIT", "B_BIT", "BAUDRATE", "HOST_ADDRESS"]
