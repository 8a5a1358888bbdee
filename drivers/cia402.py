"""CiA 402 (CANopen drives and motion control) constants and pure helpers.

Shared by the bench master (``drivers.canopen_wheel``), the listen-only decoder
(``drivers.can_decoder``) and the simulated drive (``sim.cia402_drive``) so every side speaks
from one table. Nothing here touches a bus.

Contents: the packaged EDS and the one loader of every EDS (``load_eds``: parsed and checked for
what the CiA 402 path needs, ``EdsError`` otherwise), object indices, NMT states and commands,
COB-ID bases, EMCY codes and error register bits, SDO abort codes, the frame layouts of RPDO1 /
TPDO1 / EMCY / heartbeat / NMT with their encoders and decoders, the statusword -> state decoding
of CiA 402 (Table "state coding"), controlword commands and the step that moves a drive toward
OPERATION ENABLED from any state (fault reset on a rising edge of bit 7), torque per-mille
scaling, velocity unit scaling and EMCY error-code names (CiA 301 / CiA 402 error code classes).
"""
from __future__ import annotations

import configparser
import io
import math
import re
import struct
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import Any

from rwdither.fsw.errors import ExitCode, RwditherError


# --------------------------------------------------------------------------------------------
# Object dictionary indices
# --------------------------------------------------------------------------------------------
def default_eds_path() -> str:
    """Path of the packaged EDS of the drive (``configs/rwdither_drive.eds``): the object
    dictionary both the master's ``RemoteNode`` and the simulated drive's ``LocalNode`` load."""
    return str(resources.files("rwdither.configs").joinpath("rwdither_drive.eds"))


DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005
SYNC_PRODUCER_BIT = 1 << 30      # 0x1005 bit 30: the device generates SYNC (CiA 301)
CYCLE_PERIOD = 0x1006            # communication cycle period, UNSIGNED32 in microseconds
DEVICE_NAME = 0x1008
COB_ID_EMCY = 0x1014
HEARTBEAT_CONSUMER = 0x1016      # sub n: (node_id << 16) | time_ms
HEARTBEAT_PRODUCER = 0x1017      # UNSIGNED16 in milliseconds
IDENTITY = 0x1018
RPDO1_COMM = 0x1400
RPDO1_MAP = 0x1600
TPDO1_COMM = 0x1800
TPDO1_MAP = 0x1A00

ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072              # per mille of rated torque
TORQUE_DEMAND = 0x6074
RATED_CURRENT = 0x6075           # UNSIGNED32 in mA
RATED_TORQUE = 0x6076            # UNSIGNED32 in mN-m
TORQUE_ACTUAL = 0x6077
TORQUE_SLOPE = 0x6087            # per mille per second (0 = step)
SI_UNIT_VELOCITY = 0x60A9        # CiA 402 SI unit code of velocity objects (0x606C)
INTERPOLATION_PERIOD = 0x60C2    # sub 1: period value, sub 2: period index (10^index s)
SUPPORTED_DRIVE_MODES = 0x6502

#: Device type 0x1000, bits 0-15: the device profile number of a CiA 402 drive.
DEVICE_PROFILE_CIA402 = 402

#: PDO communication and mapping parameters (RPDO 0x1400-0x17FF, TPDO 0x1800-0x1BFF).
PDO_PARAMETERS_FIRST = 0x1400
PDO_PARAMETERS_LAST = 0x1BFF
#: PDO transmission types (sub 2 of the communication parameter): 1..240 synchronous, every
#: n-th SYNC; above 240 RTR or event driven.
PDO_TRANS_EVERY_SYNC = 1
PDO_TRANS_SYNC_MAX = 240

#: Modes of operation (0x6060) used here (0: no mode).
MODE_NONE = 0
MODE_PROFILE_TORQUE = 4          # "tq"
MODE_CYCLIC_SYNC_TORQUE = 10     # "cst"
MODES = {"tq": MODE_PROFILE_TORQUE, "cst": MODE_CYCLIC_SYNC_TORQUE}

#: Supported drive modes bits (0x6502): bit 3 tq, bit 9 cst.
SUPPORTED_MODES_BITS = (1 << 3) | (1 << 9)
MODE_SUPPORT_BIT = {MODE_PROFILE_TORQUE: 3, MODE_CYCLIC_SYNC_TORQUE: 9}
MODE_NAMES = {MODE_PROFILE_TORQUE: "profile torque (tq, 4)",
              MODE_CYCLIC_SYNC_TORQUE: "cyclic synchronous torque (cst, 10)"}


def offered_torque_mode(supported_modes: int, preferred: str = "cst") -> str:
    """The ``can.mode`` name to configure for a drive whose 0x6502 reads ``supported_modes``:
    ``preferred`` where the drive offers it, else the other torque mode where it offers that, else
    ``preferred`` (a drive with no torque mode is refused at boot, naming 0x6502)."""
    if preferred not in MODES:
        raise ValueError(f"not a torque mode: {preferred!r} (one of {', '.join(MODES)})")
    for name in (preferred, *(n for n in MODES if n != preferred)):
        if supported_modes >> MODE_SUPPORT_BIT[MODES[name]] & 1:
            return name
    return preferred

#: Statusword bit 12 in cst: the drive follows the command value (CiA 402-2, 0x6041).
SW_FOLLOWS_COMMAND = 1 << 12

#: Objects RPDO1 and TPDO1 map, with their names for refusals.
MAPPED_OBJECT_NAMES = {0x6040: "controlword", 0x6071: "target torque", 0x6041: "statusword",
                       0x606C: "velocity actual value", 0x6077: "torque actual value"}

#: NMT states as heartbeat state bytes (CiA 301).
NMT_BOOTUP = 0x00
NMT_STOPPED = 0x04
NMT_OPERATIONAL = 0x05
NMT_PRE_OPERATIONAL = 0x7F
NMT_STATE_NAMES = {NMT_BOOTUP: "boot-up", NMT_STOPPED: "stopped", NMT_OPERATIONAL: "operational",
                   NMT_PRE_OPERATIONAL: "pre-operational"}

#: NMT commands (CiA 301): byte 0 of an NMT frame; byte 1 is the node id (0: all nodes).
NMT_START = 0x01
NMT_STOP = 0x02
NMT_ENTER_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82
NMT_RESETS = (NMT_RESET_NODE, NMT_RESET_COMMUNICATION)
#: The NMT state each state command leads to (the resets go through boot-up).
NMT_COMMAND_STATE = {NMT_START: NMT_OPERATIONAL, NMT_STOP: NMT_STOPPED,
                     NMT_ENTER_PRE_OPERATIONAL: NMT_PRE_OPERATIONAL}
NMT_DLC = 2
HEARTBEAT_DLC = 1
#: Heartbeat byte: bits 0-6 the NMT state, bit 7 the toggle bit of node guarding.
HEARTBEAT_STATE_MASK = 0x7F

#: Predefined connection set COB-ID bases (CiA 301).
COB_NMT = 0x000
COB_SYNC = 0x080
COB_EMCY = 0x080
COB_TPDO1 = 0x180
COB_RPDO1 = 0x200
COB_SDO_TX = 0x580               # server -> client
COB_SDO_RX = 0x600               # client -> server
COB_HEARTBEAT = 0x700


def node_cob_ids(node_id: int) -> tuple[int, ...]:
    """Every predefined-connection-set COB-ID of CANopen node ``node_id`` (CiA 301): EMCY, the
    four TPDOs and RPDOs, SDO both ways, heartbeat."""
    n = int(node_id)
    return (0x080 + n, 0x180 + n, 0x200 + n, 0x280 + n, 0x300 + n, 0x380 + n, 0x400 + n, 0x480 + n,
            0x500 + n, COB_SDO_TX + n, COB_SDO_RX + n, COB_HEARTBEAT + n)

#: Layout of the PDOs this project configures (see docs/bench_can.md, "PDO map").
RPDO1_MAPPING = ((CONTROLWORD, 0, 16), (TARGET_TORQUE, 0, 16))
TPDO1_MAPPING = ((STATUSWORD, 0, 16), (VELOCITY_ACTUAL, 0, 32), (TORQUE_ACTUAL, 0, 16))
RPDO1_DLC = 4
TPDO1_DLC = 8
EMCY_DLC = 8

#: Frame layouts (little endian, as mapped above).
RPDO1_FRAME = struct.Struct("<Hh")      # controlword, target torque (per mille)
TPDO1_FRAME = struct.Struct("<Hih")     # statusword, velocity actual, torque actual (per mille)
EMCY_FRAME = struct.Struct("<HB5s")     # error code, error register 0x1001, manufacturer data
assert RPDO1_FRAME.size == RPDO1_DLC and TPDO1_FRAME.size == TPDO1_DLC and EMCY_FRAME.size == EMCY_DLC

#: SDO abort codes used here (CiA 301).
SDO_ABORT_PARAM_INCOMPATIBLE = 0x06040043
SDO_ABORT_VALUE_RANGE = 0x06090030
SDO_ABORT_VALUE_TOO_HIGH = 0x06090031
SDO_ABORT_VALUE_TOO_LOW = 0x06090032

#: EMCY error codes this project sends or acts on (names in ``EMCY_NAMES``).
EMCY_ERROR_RESET = 0x0000
EMCY_GENERIC = 0x1000
EMCY_HEARTBEAT = 0x8130           # life guard or heartbeat error
EMCY_PDO_LENGTH = 0x8210          # PDO not processed due to length error
EMCY_PDO_LENGTH_EXCEEDED = 0x8220  # PDO length exceeded (the mapped bytes were applied)
EMCY_RPDO_TIMEOUT = 0x8250
#: Error register 0x1001 bits.
ERR_REG_GENERIC = 0x01
ERR_REG_COMMUNICATION = 0x10

INT16_MIN, INT16_MAX = -32768, 32767
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------
def _check_len(what: str, data: bytes, n: int) -> bytes:
    data = bytes(data)
    if len(data) != n:
        raise ValueError(f"{what} frame must have {n} data bytes, got {len(data)}")
    return data


def encode_rpdo1(controlword: int, torque_permille: int) -> bytes:
    return RPDO1_FRAME.pack(controlword, torque_permille)


def decode_rpdo1(data: bytes) -> tuple[int, int]:
    """RPDO1 data -> (controlword, target torque per mille); ValueError unless 4 bytes."""
    return RPDO1_FRAME.unpack(_check_len("RPDO1", data, RPDO1_DLC))


def encode_tpdo1(statusword: int, velocity: int, torque_permille: int) -> bytes:
    return TPDO1_FRAME.pack(statusword, velocity, torque_permille)


def decode_tpdo1(data: bytes) -> tuple[int, int, int]:
    """TPDO1 data -> (statusword, velocity actual, torque actual per mille); ValueError unless 8 bytes."""
    return TPDO1_FRAME.unpack(_check_len("TPDO1", data, TPDO1_DLC))


def encode_emcy(code: int, register: int, data: bytes = b"") -> bytes:
    """An EMCY frame's data (manufacturer data cut to 5 bytes, zero padded)."""
    return EMCY_FRAME.pack(code & 0xFFFF, register & 0xFF, bytes(data)[:5])


def decode_emcy(data: bytes) -> tuple[int, int, bytes]:
    """EMCY data -> (error code, error register, manufacturer data); ValueError unless 8 bytes."""
    return EMCY_FRAME.unpack(_check_len("EMCY", data, EMCY_DLC))


def is_error_reset(code: int) -> bool:
    """An EMCY error code of class 0x00xx: error reset / no error (CiA 301)."""
    return code & 0xFF00 == 0


def decode_heartbeat(data: bytes) -> int:
    """Heartbeat data -> NMT state (toggle bit dropped); ValueError unless 1 byte."""
    return _check_len("heartbeat", data, HEARTBEAT_DLC)[0] & HEARTBEAT_STATE_MASK


def encode_nmt(command: int, node_id: int) -> bytes:
    """An NMT frame's data (node id 0: every node)."""
    return bytes([command & 0xFF, node_id & 0x7F])


def heartbeat_consumer_entry(node_id: int, time_s: float) -> int:
    """Heartbeat consumer time 0x1016 sub n: the node id in bits 16-23, the time in ms below."""
    return (node_id << 16) | min(0xFFFF, int(round(time_s * 1000)))


def decode_heartbeat_consumer_entry(value: int) -> tuple[int, float]:
    """0x1016 sub n -> (node id, consumer time in s); node 0 or time 0: not used."""
    return (value >> 16) & 0x7F, (value & 0xFFFF) / 1000.0


# --------------------------------------------------------------------------------------------
# State machine
# --------------------------------------------------------------------------------------------
class State(IntEnum):
    """CiA 402 power drive system states."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# (mask, value) pairs of the statusword coding, CiA 402-2 Table 30.
_STATE_CODING = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

#: Statusword bits.
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5           # 1 = quick stop NOT active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11

#: The state bits a drive reports in each state (bit 4 voltage enabled where the power stage is on).
STATE_STATUSWORD = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0033,
    State.OPERATION_ENABLED: 0x0037,
    State.QUICK_STOP_ACTIVE: 0x0017,
    State.FAULT_REACTION_ACTIVE: 0x001F,
    State.FAULT: 0x0008,
}


def decode_statusword(sw: int) -> State:
    """Statusword (0x6041) -> CiA 402 state. Every 16-bit word decodes to exactly one state."""
    sw &= 0xFFFF
    for mask, value, state in _STATE_CODING:
        if sw & mask == value:
            return state
    # The codings above cover every combination of bits 0-3, 5, 6 that a drive may show except
    # the ones that mean nothing in CiA 402; a drive showing those is not ready.
    return State.NOT_READY_TO_SWITCH_ON


#: Controlword (0x6040) commands, CiA 402-2 Table 27.
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_DISABLE_OPERATION = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080


class Command(IntEnum):
    """A decoded controlword command (what the drive's state machine acts on)."""

    NONE = 0
    SHUTDOWN = 1
    SWITCH_ON = 2
    ENABLE_OPERATION = 3
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5
    DISABLE_OPERATION = 6


def decode_controlword(cw: int) -> Command:
    """Controlword bits 0-3 -> command (bit 7 fault reset is edge-triggered: see ``fault_reset_edge``).

    ``SWITCH_ON`` and ``DISABLE_OPERATION`` share a code (0x07); the state decides which applies.
    """
    if cw & 0x02 == 0:                    # bit 1 enable voltage low
        return Command.DISABLE_VOLTAGE
    if cw & 0x04 == 0:                    # bit 2 quick stop low (active low)
        return Command.QUICK_STOP
    if cw & 0x01 == 0:                    # xxx0 x110
        return Command.SHUTDOWN
    if cw & 0x08 == 0:                    # xxx0 0111
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION       # xxx0 1111


def fault_reset_edge(previous_cw: int, cw: int) -> bool:
    """True on a 0 -> 1 transition of controlword bit 7 (the fault reset command)."""
    return bool(cw & CW_FAULT_RESET) and not (previous_cw & CW_FAULT_RESET)


def next_state(state: State, previous_cw: int, cw: int) -> State:
    """The drive side of the state machine: state after writing ``cw`` (transitions 2-16).

    Automatic transitions (0, 1 after power-up, 13/14 fault reaction, 12 after quick stop) are
    the drive's business and not made here.
    """
    if state == State.FAULT:
        return State.SWITCH_ON_DISABLED if fault_reset_edge(previous_cw, cw) else state
    if state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
        return state
    cmd = decode_controlword(cw)
    if state == State.SWITCH_ON_DISABLED:
        return State.READY_TO_SWITCH_ON if cmd == Command.SHUTDOWN else state
    if state == State.READY_TO_SWITCH_ON:
        if cmd == Command.SWITCH_ON:
            return State.SWITCHED_ON
        if cmd == Command.ENABLE_OPERATION:       # 3 + 4 in one write, allowed by CiA 402
            return State.OPERATION_ENABLED
        if cmd in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
            return State.SWITCH_ON_DISABLED
        return state
    if state == State.SWITCHED_ON:
        if cmd == Command.ENABLE_OPERATION:
            return State.OPERATION_ENABLED
        if cmd == Command.SHUTDOWN:
            return State.READY_TO_SWITCH_ON
        if cmd in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
            return State.SWITCH_ON_DISABLED
        return state
    if state == State.OPERATION_ENABLED:
        if cmd == Command.SWITCH_ON:               # i.e. disable operation
            return State.SWITCHED_ON
        if cmd == Command.SHUTDOWN:
            return State.READY_TO_SWITCH_ON
        if cmd == Command.DISABLE_VOLTAGE:
            return State.SWITCH_ON_DISABLED
        if cmd == Command.QUICK_STOP:
            return State.QUICK_STOP_ACTIVE
        return state
    if state == State.QUICK_STOP_ACTIVE:
        if cmd == Command.DISABLE_VOLTAGE:
            return State.SWITCH_ON_DISABLED
        if cmd == Command.ENABLE_OPERATION:
            return State.OPERATION_ENABLED
        return state
    return state


def controlword_toward_enabled(state: State, previous_cw: int) -> int | None:
    """Master side: the next controlword that moves a drive in ``state`` toward OPERATION ENABLED.

    Returns ``None`` while the drive must be left alone (NOT READY, FAULT REACTION ACTIVE: both
    end by themselves). In FAULT the reset needs a rising edge of bit 7, so if the previous
    controlword already had bit 7 set the step is 0x0000 first and 0x0080 on the next call.
    QUICK STOP ACTIVE is left through DISABLE VOLTAGE (transition 12), which every drive
    supports, rather than transition 16, which depends on the quick stop option code.
    """
    if state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE):
        return None
    if state == State.FAULT:
        return CW_DISABLE_VOLTAGE if previous_cw & CW_FAULT_RESET else CW_FAULT_RESET
    if state == State.QUICK_STOP_ACTIVE:
        return CW_DISABLE_VOLTAGE
    if state == State.SWITCH_ON_DISABLED:
        return CW_SHUTDOWN
    if state == State.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    return CW_ENABLE_OPERATION   # SWITCHED_ON, OPERATION_ENABLED (hold)


def state_name(state: State) -> str:
    return state.name.lower()


# --------------------------------------------------------------------------------------------
# Scaling
# --------------------------------------------------------------------------------------------
def torque_nm_to_permille(torque_nm: float, rated_nm: float) -> int:
    """Torque in N-m -> CiA 402 torque value (INTEGER16, per mille of rated torque).

    Rounds to the nearest per mille (half away from zero) and saturates to the INTEGER16 range.
    Raises ValueError for a non-finite torque or a non-positive rated torque.
    """
    if not math.isfinite(torque_nm):
        raise ValueError(f"torque must be finite, got {torque_nm!r}")
    if not (rated_nm > 0.0 and math.isfinite(rated_nm)):
        raise ValueError(f"rated torque must be > 0, got {rated_nm!r}")
    x = torque_nm / rated_nm * 1000.0
    pm = math.floor(abs(x) + 0.5)
    pm = int(math.copysign(pm, x)) if pm else 0
    return max(INT16_MIN, min(INT16_MAX, pm))


def permille_to_torque_nm(permille: int, rated_nm: float) -> float:
    """CiA 402 torque value (per mille of rated) -> N-m."""
    return permille * rated_nm / 1000.0


def max_permille_within(limit_nm: float, rated_nm: float) -> int:
    """Largest per-mille value whose torque does not exceed ``limit_nm`` (saturated to INTEGER16).

    Used to clamp in the per-mille domain, so rounding can never put a torque above the limit
    on the wire.
    """
    if limit_nm <= 0.0:
        return 0
    # The small relative slack absorbs float error when the limit is an exact per-mille multiple.
    return int(min(INT16_MAX, math.floor(limit_nm / rated_nm * 1000.0 * (1.0 + 1e-12))))


_TWO_PI = 2.0 * math.pi


def velocity_raw_per_rad_s(unit: str, scale: float) -> float:
    """Velocity-actual (0x606C) increments per rad/s.

    ``rpm``: raw = rpm * scale; ``rad_s``: raw = rad/s * scale; ``counts``: raw is encoder
    counts per second with ``scale`` counts per revolution.
    """
    if not scale > 0.0:
        raise ValueError(f"velocity scale must be > 0, got {scale!r}")
    if unit == "rpm":
        return scale * 60.0 / _TWO_PI
    if unit == "rad_s":
        return scale
    if unit == "counts":
        return scale / _TWO_PI
    raise ValueError(f"velocity unit must be rpm, rad_s or counts, got {unit!r}")


def encode_velocity(rate_rad_s: float, unit: str, scale: float) -> int:
    """rad/s -> INTEGER32 velocity actual (rounded, saturated)."""
    raw = round(rate_rad_s * velocity_raw_per_rad_s(unit, scale))
    return max(INT32_MIN, min(INT32_MAX, int(raw)))


def decode_velocity(raw: int, unit: str, scale: float) -> float:
    """INTEGER32 velocity actual -> rad/s."""
    return raw / velocity_raw_per_rad_s(unit, scale)


# --------------------------------------------------------------------------------------------
# EMCY
# --------------------------------------------------------------------------------------------
EMCY_NAMES = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit at outputs",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x5000: "device hardware",
    0x6010: "software reset (watchdog)",
    0x6320: "parameter error",
    0x7121: "motor blocked",
    0x7300: "sensor",
    0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8250: "RPDO timeout",
    0x8400: "velocity speed controller",
    0x8611: "following error",
    0xFF00: "device specific",
}

_EMCY_CLASSES = (
    (0xFF00, 0x0000, "error reset / no error"),
    (0xFF00, 0x1000, "generic error"),
    (0xF000, 0x2000, "current"),
    (0xF000, 0x3000, "voltage"),
    (0xF000, 0x4000, "temperature"),
    (0xFF00, 0x5000, "device hardware"),
    (0xF000, 0x6000, "device software"),
    (0xFF00, 0x7000, "additional modules"),
    (0xF000, 0x7000, "additional modules"),
    (0xF000, 0x8000, "monitoring"),
    (0xFF00, 0x9000, "external error"),
    (0xFF00, 0xF000, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
)


def emcy_name(code: int) -> str:
    """A readable name for an EMCY error code: exact if known, else its CiA 301 class."""
    code &= 0xFFFF
    if code in EMCY_NAMES:
        return EMCY_NAMES[code]
    for mask, value, name in _EMCY_CLASSES:
        if code & mask == value:
            return name
    return "unknown"


#: EMCY codes that are counted and logged but not fatal by default (CAN controller warnings).
DEFAULT_EMCY_INFORMATIONAL = "0x8110,0x8120,0x8140"


def parse_emcy_patterns(text: str) -> tuple[tuple[int, int], ...]:
    """``'0x8110, 0x42xx'`` -> ((mask, value), ...): four hex digits each, ``x`` any digit.

    Raises ValueError naming the bad item."""
    out = []
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        body = item[2:] if len(item) == 6 and item[:2].lower() == "0x" else item   # "0x00" is 0, x, 0, 0
        if len(body) != 4 or any(c not in "0123456789abcdefABCDEFxX" for c in body):
            raise ValueError(f"EMCY code pattern must be four hex digits, x for any (0x81xx), got {item!r}")
        mask = value = 0
        for c in body:
            mask <<= 4
            value <<= 4
            if c not in "xX":
                mask |= 0xF
                value |= int(c, 16)
        out.append((mask, value))
    return tuple(out)


def emcy_matches(code: int, patterns: tuple[tuple[int, int], ...]) -> bool:
    return any(code & m == v for m, v in patterns)


#: SI unit codes (CiA 402 / CiA 303-2) used for velocity: numerator, denominator.
_SI_REVOLUTION = 0xB4
_SI_RADIAN = 0x10
_SI_SECOND = 0x03
_SI_MINUTE = 0x47


def velocity_unit_from_si(code: int) -> tuple[str, float] | None:
    """0x60A9 SI unit velocity -> (velocity_unit, velocity_scale) of ``velocity_raw_per_rad_s``,
    or None for a unit this project does not decode. Bits 31-24 the prefix (signed power of ten
    of one increment), 23-16 the numerator unit, 15-8 the denominator unit."""
    prefix = (code >> 24) & 0xFF
    prefix = prefix - 256 if prefix > 127 else prefix
    num_u, den_u = (code >> 16) & 0xFF, (code >> 8) & 0xFF
    per_unit = 10.0 ** (-prefix)
    if num_u == _SI_REVOLUTION and den_u == _SI_MINUTE:
        return "rpm", per_unit
    if num_u == _SI_REVOLUTION and den_u == _SI_SECOND:
        return "rpm", per_unit / 60.0
    if num_u == _SI_RADIAN and den_u == _SI_SECOND:
        return "rad_s", per_unit
    return None


def fault_reason_for_emcy(code: int) -> str:
    """The fault string a driver reports for an EMCY (``emcy:0x2310``)."""
    return f"emcy:0x{code & 0xFFFF:04X}"


# --------------------------------------------------------------------------------------------
# EDS: the one loader
# --------------------------------------------------------------------------------------------
class EdsError(RwditherError, ValueError):
    """An EDS that cannot be read, or lacks what the CiA 402 path needs: one line naming the
    file and what is wrong (the section and key, or the object). Bad input (exit 2)."""

    exit_code = ExitCode.BAD_INPUT


_U8, _I8, _U16, _I16, _U32, _I32 = 0x05, 0x02, 0x06, 0x03, 0x07, 0x04
#: CiA 301 integer data types (BOOLEAN, INTEGER8..64, UNSIGNED8..64).
_INTEGERS = (0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x10, 0x12, 0x13, 0x14, 0x15, 0x16, 0x18, 0x19, 0x1A,
             0x1B)
_TYPE_NAMES = {0x01: "BOOLEAN", 0x02: "INTEGER8", 0x03: "INTEGER16", 0x04: "INTEGER32", 0x05: "UNSIGNED8",
               0x06: "UNSIGNED16", 0x07: "UNSIGNED32", 0x08: "REAL32", 0x09: "VISIBLE_STRING",
               0x0A: "OCTET_STRING", 0x0B: "UNICODE_STRING", 0x0F: "DOMAIN", 0x11: "REAL64", 0x15: "INTEGER64",
               0x1B: "UNSIGNED64"}

#: What the driver and the emulated drive use of a drive's dictionary: (index, sub, name, data types
#: allowed (None: any integer), access needed ("r", "w", "rw"), required). A scalar object (sub
#: None) must be a VAR; one with a sub an ARRAY or RECORD holding that sub. The types the code packs
#: with a fixed layout (struct) are the CiA 301 / 402 ones.
EDS_OBJECTS: tuple[tuple[int, int | None, str, tuple[int, ...] | None, str, bool], ...] = (
    (DEVICE_TYPE, None, "device type", None, "r", True),
    (SUPPORTED_DRIVE_MODES, None, "supported drive modes", None, "r", True),
    (CONTROLWORD, None, "controlword", (_U16,), "rw", True),
    (STATUSWORD, None, "statusword", (_U16,), "r", True),
    (MODES_OF_OPERATION, None, "modes of operation", (_I8,), "rw", True),
    (MODES_OF_OPERATION_DISPLAY, None, "modes of operation display", (_I8,), "r", True),
    (TARGET_TORQUE, None, "target torque", (_I16,), "rw", True),
    (TORQUE_ACTUAL, None, "torque actual value", (_I16,), "r", True),
    (VELOCITY_ACTUAL, None, "velocity actual value", (_I32,), "r", True),
    (HEARTBEAT_PRODUCER, None, "producer heartbeat time", (_U16,), "rw", True),
    (RPDO1_COMM, 1, "RPDO1 COB-ID", (_U32,), "rw", True),
    (RPDO1_COMM, 2, "RPDO1 transmission type", (_U8,), "rw", True),
    (RPDO1_MAP, 0, "RPDO1 number of mapped objects", (_U8,), "rw", True),
    (RPDO1_MAP, 1, "RPDO1 mapping entry 1", (_U32,), "rw", True),
    (RPDO1_MAP, 2, "RPDO1 mapping entry 2", (_U32,), "rw", True),
    (TPDO1_COMM, 1, "TPDO1 COB-ID", (_U32,), "rw", True),
    (TPDO1_COMM, 2, "TPDO1 transmission type", (_U8,), "rw", True),
    (TPDO1_MAP, 0, "TPDO1 number of mapped objects", (_U8,), "rw", True),
    (TPDO1_MAP, 1, "TPDO1 mapping entry 1", (_U32,), "rw", True),
    (TPDO1_MAP, 2, "TPDO1 mapping entry 2", (_U32,), "rw", True),
    (TPDO1_MAP, 3, "TPDO1 mapping entry 3", (_U32,), "rw", True),
    (ERROR_REGISTER, None, "error register", None, "r", False),
    (COB_ID_SYNC, None, "COB-ID SYNC", (_U32,), "r", False),
    (CYCLE_PERIOD, None, "communication cycle period", (_U32,), "r", False),
    (COB_ID_EMCY, None, "COB-ID EMCY", None, "r", False),
    (HEARTBEAT_CONSUMER, 1, "consumer heartbeat time", (_U32,), "r", False),
    (ERROR_CODE, None, "error code", None, "r", False),
    (QUICK_STOP_OPTION, None, "quick stop option code", None, "r", False),
    (MAX_TORQUE, None, "max torque", None, "r", False),
    (TORQUE_DEMAND, None, "torque demand", None, "r", False),
    (RATED_CURRENT, None, "motor rated current", None, "r", False),
    (RATED_TORQUE, None, "motor rated torque", None, "r", False),
    (TORQUE_SLOPE, None, "torque slope", None, "r", False),
    (SI_UNIT_VELOCITY, None, "SI unit velocity", None, "r", False),
    (INTERPOLATION_PERIOD, 1, "interpolation time period value", None, "r", False),
    (INTERPOLATION_PERIOD, 2, "interpolation time index", (_I8,), "r", False),
)


def _is_var(obj: Any) -> bool:
    import canopen
    return isinstance(obj, canopen.objectdictionary.ODVariable)


def _eds_check_object(od: Any, index: int, sub: int | None, name: str, types: tuple[int, ...] | None,
                      access: str, required: bool) -> str | None:
    """What is wrong with one object of ``EDS_OBJECTS`` in ``od`` (None: fine)."""
    where = f"0x{index:04X}" if sub is None else f"0x{index:04X}:{sub:02X}"
    if index not in od:
        return f"lacks {where} ({name})" if required else None
    obj = od[index]
    if sub is None:
        if not _is_var(obj):
            return f"{where} ({name}) must be a VAR, it is an ARRAY or RECORD"
        var = obj
    else:
        if _is_var(obj):
            return f"0x{index:04X} must be an ARRAY or RECORD (it holds {name} in sub {sub}), it is a VAR"
        if sub not in obj:
            return f"lacks {where} ({name})" if required else None
        var = obj[sub]
    dt = var.data_type
    if (types is None and dt not in _INTEGERS) or (types is not None and dt not in types):
        want = "an integer type" if types is None else " or ".join(_TYPE_NAMES[t] for t in types)
        return f"{where} ({name}) has DataType 0x{dt:04X} ({_TYPE_NAMES.get(dt, 'unknown')}), expected {want}"
    if ("r" in access and not var.readable) or ("w" in access and not var.writable):
        need = {"r": "readable", "w": "writable", "rw": "readable and writable"}[access]
        return f"{where} ({name}) has AccessType {var.access_type!r}, must be {need}"
    if sub is not None and not isinstance(var.default, (int, type(None))):
        return f"{where} ({name}) has DefaultValue {var.default!r}, expected an integer"
    return None


def _eds_check_pdos(od: Any) -> str | None:
    """Every PDO the dictionary declares: what the emulated drive reads of it at NMT start (the
    COB-ID and transmission type of its communication parameter, the count and the entries of its
    mapping, each naming an object of the dictionary) has an integer default."""
    for first in (0x1400, 0x1800):
        for comm in range(first, first + 0x200):
            if comm not in od:
                continue
            obj = od[comm]
            if _is_var(obj):
                return f"0x{comm:04X} (PDO communication parameter) must be a RECORD, it is a VAR"
            for sub, what in ((1, "COB-ID"), (2, "transmission type")):
                if sub not in obj:
                    return f"lacks 0x{comm:04X}:{sub:02X} (PDO {what})"
                if not isinstance(obj[sub].default, int) or obj[sub].data_type not in _INTEGERS:
                    return f"0x{comm:04X}:{sub:02X} (PDO {what}) needs an integer DefaultValue"
            for sub in (3, 5, 6):
                if sub in obj and obj[sub].data_type not in _INTEGERS:
                    return f"0x{comm:04X}:{sub:02X} (PDO parameter) has DataType 0x{obj[sub].data_type:04X}, " \
                           f"expected an integer type"
            mp = comm + 0x200
            if mp not in od:
                return f"lacks 0x{mp:04X} (the mapping of PDO 0x{comm:04X})"
            m = od[mp]
            if _is_var(m):
                return f"0x{mp:04X} (PDO mapping parameter) must be a RECORD or ARRAY, it is a VAR"
            if 0 not in m or not isinstance(m[0].default, int) or m[0].data_type not in _INTEGERS:
                return f"0x{mp:04X}:00 (number of mapped objects) needs an integer DefaultValue"
            n = m[0].default
            if not 0 <= n <= 64:
                return f"0x{mp:04X}:00 (number of mapped objects) is {n}, must be 0..64"
            bits = 0
            for k in range(1, n + 1):
                if k not in m or not isinstance(m[k].default, int) or m[k].data_type not in _INTEGERS:
                    return f"0x{mp:04X}:{k:02X} (mapping entry {k} of {n}) needs an integer DefaultValue"
                v = m[k].default
                index, sub, size = v >> 16 & 0xFFFF, v >> 8 & 0xFF, v & 0x7F
                if not (index and size):
                    continue
                bits += size
                target = od[index] if index in od else None
                if target is not None and not _is_var(target):
                    target = target[sub] if sub in target else None
                if target is None:
                    return f"0x{mp:04X}:{k:02X} maps 0x{index:04X}:{sub:02X}, which the EDS lacks"
            if bits > 64:
                return f"0x{mp:04X} maps {bits} bits, more than the 64 of a CAN frame"
    return None


def _eds_text_check(parser: configparser.RawConfigParser) -> str | None:
    """The keys canopen converts without checking, each named (section and key) where it is bad."""
    def num(section: str, key: str, required: bool = True) -> str | None:
        if not parser.has_option(section, key):
            return f"[{section}] lacks {key}" if required else None
        value = parser.get(section, key)
        try:
            int(value, 0)
        except ValueError:
            return f"[{section}] {key}={value!r} is not an integer"
        return None

    indices = {s.upper() for s in parser.sections() if re.match(r"^[0-9A-Fa-f]{4}$", s)}
    for section in parser.sections():
        if section == "Comments" and (e := num(section, "Lines")):
            return e
        if section == "Comments":
            if int(parser.get(section, "Lines"), 0) > len(parser.options(section)):
                return f"[Comments] Lines={parser.get(section, 'Lines')}: more than the section holds"
            for k in range(1, int(parser.get(section, "Lines"), 0) + 1):
                if not parser.has_option(section, f"Line{k}"):
                    return f"[Comments] Lines={parser.get(section, 'Lines')} but it lacks Line{k}"
        if section == "DeviceInfo":
            for key in ("VendorNumber", "ProductNumber", "RevisionNumber", "SimpleBootUpMaster",
                        "SimpleBootUpSlave", "Granularity", "DynamicChannelsSupported", "GroupMessaging",
                        "NrOfRXPDO", "NrOfTXPDO", "LSS_Supported",
                        *(f"BaudRate_{r}" for r in (10, 20, 50, 125, 250, 500, 800, 1000))):
                if e := num(section, key, required=False):
                    return e
        if section == "DeviceComissioning":
            for key in ("Baudrate", "NodeID"):
                if e := num(section, key, required=False):
                    return e
        if re.match(r"^[Dd]ummy[Uu]sage$", section):
            for k in range(1, 8):
                if e := num(section, f"Dummy{k:04d}"):
                    return e
        is_index = re.match(r"^[0-9A-Fa-f]{4}$", section)
        sub = re.match(r"^([0-9A-Fa-f]{4})[S|s]ub([0-9A-Fa-f]+)$", section)
        names = re.match(r"^([0-9A-Fa-f]{4})Name", section)
        if is_index or sub:
            if not parser.has_option(section, "ParameterName"):
                return f"[{section}] lacks ParameterName"
            if e := num(section, "ObjectType", required=False):
                return e
        if sub and sub.group(1).upper() not in indices:
            return f"[{section}] is a sub-index of [{sub.group(1)}], which the EDS lacks"
        if sub and int(sub.group(2), 16) > 0xFF:
            return f"[{section}]: sub-index 0x{sub.group(2)} is beyond 0xFF"
        var = bool(sub) or (is_index and (not parser.has_option(section, "ObjectType")
                                          or int(parser.get(section, "ObjectType"), 0) in (2, 7)
                                          or (int(parser.get(section, "ObjectType"), 0) == 8
                                              and parser.has_option(section, "CompactSubObj"))))
        if var:
            if e := num(section, "DataType"):
                return e
            if not parser.has_option(section, "AccessType"):
                return f"[{section}] lacks AccessType"
            access = parser.get(section, "AccessType").lower()
            if access not in ("ro", "wo", "rw", "rwr", "rww", "const"):
                return f"[{section}] AccessType={access!r} is not one of ro, wo, rw, rwr, rww, const"
            if e := num(section, "PDOMapping", required=False):
                return e
            dt = int(parser.get(section, "DataType"), 0)
            if dt > 0x1B and parser.has_section(f"{dt:X}sub1"):
                if e := num(f"{dt:X}sub1", "DefaultValue"):
                    return e
        if names:
            if names.group(1).upper() not in indices:
                return f"[{section}] names the sub-indices of [{names.group(1)}], which the EDS lacks"
            if e := num(section, "NrOfEntries"):
                return e
            base = names.group(1)
            if not parser.has_option(base, "CompactSubObj"):
                return f"[{section}]: [{base}] has no CompactSubObj"
            if int(parser.get(section, "NrOfEntries"), 0) > len(parser.options(section)):
                return f"[{section}] NrOfEntries={parser.get(section, 'NrOfEntries')}: more than the section holds"
            for k in range(1, int(parser.get(section, "NrOfEntries"), 0) + 1):
                if not parser.has_option(section, str(k)):
                    return f"[{section}] NrOfEntries={parser.get(section, 'NrOfEntries')} but it lacks {k}"
    return None


def _eds_text(path: str) -> str:
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise EdsError(f"EDS {path}: cannot read it: {e.strerror or e}") from None
    if not data.strip():
        raise EdsError(f"EDS {path}: the file is empty")
    if b"\x00" in data:
        raise EdsError(f"EDS {path}: not a text file (NUL bytes)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")      # vendors' tools write their code page; every byte decodes


def _one_line(e: Exception) -> str:
    return f"not readable as an EDS: {type(e).__name__}: {(str(e).splitlines() or [''])[0][:120]}"


def _eds_sections(text: str) -> list[str]:
    return [m.group(1).strip() for m in re.finditer(r"^\s*\[([^\]\n]*)\]", text, re.M)]


def _eds_problem(text: str, path: str) -> str | None:
    """Why canopen could not read ``text``: the line, section and key where that can be said."""
    parser = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    parser.optionxform = str          # type: ignore[assignment,method-assign]  # as canopen reads it
    try:
        parser.read_string(text, source=path)
    except configparser.DuplicateSectionError as e:
        return f"line {e.lineno}: section [{e.section}] appears twice"
    except configparser.DuplicateOptionError as e:
        return f"line {e.lineno}: [{e.section}] {e.option} appears twice"
    except configparser.MissingSectionHeaderError as e:
        return f"line {e.lineno}: {e.line.strip()[:60]!r} before any [section]"
    except configparser.ParsingError as e:
        lineno, line = e.errors[0]
        return f"line {lineno}: not a key=value line: {line.strip()[:60]!r}"
    except configparser.Error as e:
        return str(e).splitlines()[0]
    try:
        return _eds_text_check(parser)
    except (ValueError, configparser.Error) as e:      # a count that is no number, checked above
        return str(e).splitlines()[0]


def load_eds(path: str | Path, node_id: int) -> Any:
    """Read the EDS at ``path`` for node ``node_id`` into a canopen ``ObjectDictionary`` and check
    what the driver (``drivers.canopen_wheel``) and the emulated drive (``sim.cia402_drive``) use of
    it (``EDS_OBJECTS``, every PDO's parameters). Raises ``EdsError``, one line naming the file and
    the section/key or the object; nothing goes on a bus. The one loader of every EDS path."""
    import canopen
    from canopen.objectdictionary import eds as canopen_eds

    path = str(path)
    text = _eds_text(path)
    try:
        od = canopen_eds.import_eds(io.StringIO(text), int(node_id))
    except Exception as e:  # noqa: BLE001  (canopen's parser raises what it meets: named below, one line)
        raise EdsError(f"EDS {path}: {_eds_problem(text, path) or _one_line(e)}") from None
    if not any(re.match(r"^[0-9A-Fa-f]{4}$", s) for s in _eds_sections(text)):
        raise EdsError(f"EDS {path}: no object sections ([1000], [6040], ...): not an EDS")
    if not isinstance(od, canopen.objectdictionary.ObjectDictionary):
        raise EdsError(f"EDS {path}: not readable as an EDS")
    for entry in EDS_OBJECTS:
        problem = _eds_check_object(od, *entry)
        if problem:
            index = entry[0]
            hint = ""
            if problem.startswith("lacks") and index == TARGET_TORQUE and SUPPORTED_DRIVE_MODES in od:
                var = od[SUPPORTED_DRIVE_MODES]
                modes = var.default if isinstance(var, canopen.objectdictionary.ODVariable) else None
                if isinstance(modes, int) and not modes & SUPPORTED_MODES_BITS:
                    hint = (f": no torque mode (its 0x6502 supported drive modes default 0x{modes:08X} has "
                            f"neither profile torque, bit 3, nor cyclic synchronous torque, bit 9)")
            elif problem.startswith("lacks") and index in MAPPED_OBJECT_NAMES:
                hint = ", which the driver maps into a PDO: not a torque drive, or the wrong EDS"
            raise EdsError(f"EDS {path}: {problem}{hint}")
    problem = _eds_check_pdos(od) or _eds_check_defaults(od)
    if problem:
        raise EdsError(f"EDS {path}: {problem}")
    return od


def _eds_check_defaults(od: Any) -> str | None:
    """Every DefaultValue fits its object's DataType (the emulated drive answers with it)."""
    for obj in od.values():
        for var in ([obj] if _is_var(obj) else list(obj.values())):
            if var.default is None:
                continue
            try:
                var.encode_raw(var.default)
            except (ValueError, TypeError, OverflowError, struct.error, AttributeError, KeyError):
                where = f"0x{var.index:04X}" if _is_var(obj) else f"0x{var.index:04X}:{var.subindex:02X}"
                return (f"{where} ({var.name}) DefaultValue {var.default_raw!r} does not fit its DataType "
                        f"0x{var.data_type:04X} ({_TYPE_NAMES.get(var.data_type, 'unknown')})")
    return None
