"""The OreSat reaction wheel over CANopen (canopen + python-can): a ``WheelBackend``.

The wheel is a CANopen node with a manufacturer block (0x4000..0x4007), not a CiA 402 drive
(docs/wheels.md, section ``oresat``, names the sources and where they disagree):

    0x4000 ctrl_stat   :01 current_state u8, :02 procedure_result u8, :03 errors u32  -> TPDO1 (6 bytes)
    0x4001 motor       :01 velocity f32 rev/s, :02 current f32 A                     -> TPDO2 (8 bytes)
    0x4002 bus, 0x4003 temperature                                                   -> TPDO3, TPDO4
    0x4004 requested   :01 state u8 (1 idle, 4 torque control, 13 clear errors)      <- SDO
    0x4005 signals     :01 setpoint f32 (torque control: N-m)                        <- SDO
    0x4007 reboot      :01 request u8

TPDOs are event-timer driven (transmission type 0xFE): every 100 ms in a control state, 5000 ms
in idle; heartbeat 1000 ms; 1 Mbit/s; node ids 0x3C, 0x40, 0x44, 0x48 (wheels 1-4).

``OresatWheel`` on ``drivers.base.PeriodicDevice``: ``_open`` boots (SDO: device type, 0x4000
present, the TPDO1/TPDO2 COB-IDs and mappings, heartbeat producer time, errors cleared once if
latched -> NMT start -> requested state 4, read back -> setpoint nudged to 0), ``_cycle`` is one
drive cycle (supervision, then the torque setpoint by expedited SDO when its float32 value changed:
the wheel acts on a setpoint only when it differs from the last one it saw, so an unchanged one is
not sent again), ``_close`` writes setpoint 0, then idle.

Speed: TPDO2's float rev/s, kept as ``drive_rate_rad_s`` (the bench's high-rate column) and
re-quantized to the config's tach word by ``read_tach``. Between TPDO2s (10 Hz in torque control,
the drive cycles at 100 Hz) the driver holds the last speed; the ``TachSample`` is stamped with the
mission time the TPDO2 arrived at (its age is ``now - t_s``) and keeps its sequence number, so the
flight code sees a new sample only when the wheel sent one.

Supervision (each a latched fault, the first kept in ``fault``): ``heartbeat_lost``,
``tpdo_timeout`` (no TPDO2 for ``tpdo_timeout_s``), ``wheel_error`` (a non-zero error word in TPDO1
or an EMCY), ``wheel_state`` (TPDO1 shows the wheel out of torque control), ``wheel_reset`` (a
boot-up frame), ``wheel_not_operational`` (heartbeat not operational), ``silent`` (three setpoint writes in a
row unanswered), ``sdo_failed`` (three in a row aborted), ``malformed_frames`` and ``bus_error``. On a fault
the driver writes setpoint 0, then idle, once each.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError, PeriodicDevice
from rwdither.drivers.can_decoder import _Density, open_can_bus
from rwdither.drivers.canopen_wheel import (
    DEFAULT_CAN,
    CanBusParams,
    _ClockStamp,
    _LockedLogger,
    _MasterNetwork,
    close_master_bus,
)
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import build_table
from rwdither.fsw.interfaces import SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

log = logging.getLogger(__name__)

#: the wheels' node ids (hardware straps: wheel 1..4) and the bus bit rate
NODE_IDS = (0x3C, 0x40, 0x44, 0x48)
BITRATE = 1_000_000

CTRL_STAT = 0x4000
MOTOR = 0x4001
BUS = 0x4002
TEMPERATURE = 0x4003
REQUESTED = 0x4004
SIGNALS = 0x4005
RESERVED = 0x4006
REBOOT = 0x4007

STATE_NAMES = {0: "none", 1: "idle", 2: "system_error", 3: "controller_error", 4: "torque_control",
               5: "vel_control", 6: "pos_control", 7: "motor_resistance_cal", 8: "motor_inductance_cal",
               9: "encoder_dir_cal", 10: "encoder_offset_cal", 11: "encoder_test", 12: "open_loop_control",
               13: "clear_errors", 14: "encoder_validation", 15: "offset_cal", 16: "vel_ramp_control"}
STATE_IDLE = 1
STATE_SYSTEM_ERROR = 2
STATE_CONTROLLER_ERROR = 3
STATE_TORQUE_CONTROL = 4
STATE_CLEAR_ERRORS = 13

#: bit -> name of the error word 0x4000:03
ERROR_BITS = ("inverter_calibration_invalid", "phase_currents_invalid", "phase_currents_measurement_missing",
              "pwm_timing_invalid", "pwm_timing_update_missing", "vbus_overvoltage", "vbus_undervoltage",
              "ibus_overcurrent", "motor_overcurrent", "motor_phase_leakage", "motor_resistance_out_of_range",
              "motor_inductance_out_of_range", "encoder_reading_missing", "encoder_estimate_missing",
              "encoder_reading_invalid", "encoder_failure", "phase_current_usage_missing",
              "pwm_timing_usage_missing", "phase_current_leakage", "encoder_reading_usage_missing",
              "motor_unbalanced_phases", "modulation")

COB_TPDO = (0x180, 0x280, 0x380, 0x480)
TPDO1 = struct.Struct("<BBI")        # current_state, procedure_result, errors
TPDO2 = struct.Struct("<ff")         # velocity rev/s, current A
TPDO3 = struct.Struct("<ff")         # bus voltage V, bus current A
TPDO4 = struct.Struct("<hhh")        # temperatures, 0.01 degC
#: the mapping entries (index << 16 | sub << 8 | bits) of TPDO1 and TPDO2
TPDO1_MAPPING = (0x40000108, 0x40000208, 0x40000320)
TPDO2_MAPPING = (0x40010120, 0x40010220)
TPDO_PERIOD_CONTROL_S = 0.1
TPDO_PERIOD_IDLE_S = 5.0
HEARTBEAT_PERIOD_S = 1.0
#: the largest setpoint magnitude the wheel takes (beyond it: SDO abort 0x06090030)
SETPOINT_MAX = 1e5
#: written before the first setpoint so that an edge-triggered wheel applies it (numerically zero torque)
NUDGE_NM = 1e-30
TWO_PI = 2.0 * math.pi
DEVICE_TYPE_CIA402 = 402

#: the ``can`` section defaults of an OreSat wheel (the rest as ``DEFAULT_CAN``)
ORESAT_CAN: dict[str, Any] = {"profile": "oresat", "node_id": 0x3C, "bitrate": BITRATE, "cycle_hz": 100.0,
                              "heartbeat_period_s": HEARTBEAT_PERIOD_S, "heartbeat_timeout_s": 2.5,
                              "tpdo_timeout_s": 0.35, "torque_limit_nm": 0.5}


def oresat_params(overrides: Mapping[str, Any] | None = None, path: str = "can") -> CanBusParams:
    """``DEFAULT_CAN`` with the OreSat wheel's defaults and ``overrides`` on top, validated."""
    return build_table(CanBusParams, {**DEFAULT_CAN, **ORESAT_CAN, **dict(overrides or {})}, path)


def state_name(state: int) -> str:
    return f"{STATE_NAMES.get(state, 'unknown')} ({state})"


def error_names(mask: int) -> str:
    """The error word as its bits' names (``motor_overcurrent+vbus_undervoltage``; ``bit31`` beyond the list)."""
    names = [ERROR_BITS[b] if b < len(ERROR_BITS) else f"bit{b}" for b in range(32) if mask >> b & 1]
    return "+".join(names) or "none"


def decode_tpdo1(data: bytes) -> tuple[int, int, int]:
    """TPDO1 -> (current_state, procedure_result, errors); ValueError unless 6 bytes."""
    if len(data) != TPDO1.size:
        raise ValueError(f"TPDO1 must be {TPDO1.size} bytes, got {len(data)}")
    return TPDO1.unpack(bytes(data))


def decode_tpdo2(data: bytes) -> tuple[float, float]:
    """TPDO2 -> (velocity rev/s, current A); ValueError unless 8 bytes."""
    if len(data) != TPDO2.size:
        raise ValueError(f"TPDO2 must be {TPDO2.size} bytes, got {len(data)}")
    return TPDO2.unpack(bytes(data))


def f32(x: float) -> float:
    """``x`` as the float32 the wire carries (saturating to +-inf beyond its range)."""
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


def encode_setpoint(torque_nm: float) -> bytes:
    return struct.pack("<f", f32(torque_nm))


# --------------------------------------------------------------------------------------------
# the dictionary: the EDS as oresat-configs writes it, or the same objects built here
# --------------------------------------------------------------------------------------------
_U8, _U16, _U32, _I16, _F32 = 0x05, 0x06, 0x07, 0x03, 0x08

#: what the driver and the emulator use: (index, sub, name, data type, access needed)
EDS_OBJECTS: tuple[tuple[int, int | None, str, int, str], ...] = (
    (C.DEVICE_TYPE, None, "device type", _U32, "r"),
    (C.HEARTBEAT_PRODUCER, None, "producer heartbeat time", _U16, "r"),
    (CTRL_STAT, 1, "ctrl_stat current_state", _U8, "r"),
    (CTRL_STAT, 2, "ctrl_stat procedure_result", _U8, "r"),
    (CTRL_STAT, 3, "ctrl_stat errors", _U32, "r"),
    (MOTOR, 1, "motor velocity", _F32, "r"),
    (MOTOR, 2, "motor current", _F32, "r"),
    (REQUESTED, 1, "requested state", _U8, "rw"),
    (SIGNALS, 1, "setpoint", _F32, "rw"),
    (0x1800, 1, "TPDO1 COB-ID", _U32, "r"),
    (0x1801, 1, "TPDO2 COB-ID", _U32, "r"),
    (0x1A00, 1, "TPDO1 mapping entry 1", _U32, "r"),
    (0x1A00, 2, "TPDO1 mapping entry 2", _U32, "r"),
    (0x1A00, 3, "TPDO1 mapping entry 3", _U32, "r"),
    (0x1A01, 1, "TPDO2 mapping entry 1", _U32, "r"),
    (0x1A01, 2, "TPDO2 mapping entry 2", _U32, "r"),
)


def _var(name: str, index: int, sub: int, data_type: int, access: str, default: Any) -> Any:
    v = canopen.objectdictionary.ODVariable(name, index, sub)
    v.data_type, v.access_type, v.default, v.pdo_mappable = data_type, access, default, True
    return v


def object_dictionary(node_id: int = 0x3C) -> Any:
    """The wheel's objects that the driver and the emulator use, with the defaults the wheel's EDS
    gives them (for runs without the maker's EDS file: ``can.eds`` / ``--eds`` take the file itself)."""
    od = canopen.objectdictionary.ObjectDictionary()
    od.node_id = node_id
    for index, name, typ, default in ((C.DEVICE_TYPE, "device_type", _U32, 0),
                                      (C.ERROR_REGISTER, "error_register", _U8, 0),
                                      (C.HEARTBEAT_PRODUCER, "producer_heartbeat_time", _U16,
                                       int(HEARTBEAT_PERIOD_S * 1000))):
        od.add_object(_var(name, index, 0, typ, "rw" if index == C.HEARTBEAT_PRODUCER else "ro", default))
    # (index, name, [(member name or None for a gap, data type, access, default), ...])
    records: list[tuple[int, str, list[tuple[str | None, int, str, float]]]] = [
        (CTRL_STAT, "ctrl_stat", [("current_state", _U8, "ro", 0), ("procedure_result", _U8, "ro", 0),
                                  ("errors", _U32, "ro", 0)]),
        (MOTOR, "motor", [("velocity", _F32, "ro", 0.0), ("current", _F32, "ro", 0.0)]),
        (BUS, "bus", [("voltage", _F32, "ro", 0.0), ("current", _F32, "ro", 0.0)]),
        (TEMPERATURE, "temperature", [("sensor_1", _I16, "ro", 0), ("sensor_2", _I16, "ro", 0),
                                      ("sensor_3", _I16, "ro", 0)]),
        (REQUESTED, "requested", [("state", _U8, "rw", 0)]),
        (SIGNALS, "signals", [("setpoint", _F32, "rw", 0.0), ("reserved_feedforward", _F32, "rw", 0.0)]),
        (REBOOT, "reboot", [("request", _U8, "rw", 0)]),
    ]
    for k, (cob, mapping) in enumerate(zip(COB_TPDO, (TPDO1_MAPPING, TPDO2_MAPPING, (0x40020120, 0x40020220),
                                                       (0x40030110, 0x40030210, 0x40030310)), strict=True)):
        records.append((0x1800 + k, "TPDOCommunicationParameter",
                        [("cob_id", _U32, "const", cob + node_id), ("transmission_type", _U8, "const", 0xFE),
                         ("inhibit_time", _U16, "const", 0), (None, 0, "", 0),
                         ("event_timer", _U16, "rw", int(TPDO_PERIOD_IDLE_S * 1000))]))
        records.append((0x1A00 + k, "TPDOMappingParameter",
                        [(f"mapping_object_{i + 1}", _U32, "const", m) for i, m in enumerate(mapping)]))
    for index, name, members in records:
        rec = canopen.objectdictionary.ODRecord(name, index)
        rec.add_member(_var("highest_index_supported", index, 0, _U8, "const", len(members)))
        for sub, (mname, typ, access, value) in enumerate(members, start=1):
            if mname is not None:
                rec.add_member(_var(mname, index, sub, typ, access, value))
        od.add_object(rec)
    return od


def load_oresat_eds(path: str | Path, node_id: int) -> Any:
    """Read the wheel's EDS (as ``oresat-configs eds rw_N`` writes it) for node ``node_id`` and check
    the objects of ``EDS_OBJECTS`` and the TPDO1/TPDO2 mappings. ``EdsError`` (exit 2), one line
    naming the file and the object; nothing goes on a bus."""
    from canopen.objectdictionary import eds as canopen_eds
    path = str(path)
    text = C._eds_text(path)
    try:
        import io
        od = canopen_eds.import_eds(io.StringIO(text), int(node_id))
    except Exception as e:  # noqa: BLE001  (canopen's parser raises what it meets: one line)
        raise C.EdsError(f"EDS {path}: {C._eds_problem(text, path) or C._one_line(e)}") from None
    if not isinstance(od, canopen.objectdictionary.ObjectDictionary) or not len(od):
        raise C.EdsError(f"EDS {path}: no object sections: not an EDS")
    for index, sub, name, typ, access in EDS_OBJECTS:
        problem = C._eds_check_object(od, index, sub, name, (typ,), access, True)
        if problem and typ == _F32 and "DefaultValue" in problem:
            problem = None                      # a REAL32's default is a float (its fit: _eds_check_defaults)
        if problem:
            hint = ""
            if problem.startswith("lacks") and index >= CTRL_STAT:
                hint = ": not the OreSat reaction wheel's EDS" + (" (a CiA 402 drive's: use can.profile cia402)"
                                                                 if 0x6040 in od else "")
            raise C.EdsError(f"EDS {path}: {problem}{hint}")
    for mp, want in ((0x1A00, TPDO1_MAPPING), (0x1A01, TPDO2_MAPPING)):
        got = tuple(od[mp][k].default for k in range(1, len(want) + 1))  # type: ignore[index]
        if got != want:
            raise C.EdsError(f"EDS {path}: 0x{mp:04X} maps {', '.join(f'0x{g:08X}' for g in got)}, the wheel's "
                             f"TPDO{mp - 0x19FF} is {', '.join(f'0x{w:08X}' for w in want)}")
    problem = C._eds_check_defaults(od)
    if problem:
        raise C.EdsError(f"EDS {path}: {problem}")
    return od


def dictionary(eds: str | Path | None, node_id: int) -> Any:
    """``load_oresat_eds(eds)`` when a file is named, else the built-in ``object_dictionary``."""
    return load_oresat_eds(eds, node_id) if eds else object_dictionary(node_id)


# --------------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------------
class _Listener(can.Listener):
    def __init__(self, owner: OresatWheel) -> None:
        self._owner = owner

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self._owner._on_frame(msg)
        except Exception:       # a receive thread must survive any frame
            self._owner.counters["malformed"] += 1
            log.exception("OreSat wheel: frame handling failed")

    def on_error(self, exc: Exception) -> None:
        self._owner._on_bus_error(exc)

    def stop(self) -> None:
        pass


_SDO_FAIL_LIMIT = 3           # setpoint writes in a row aborted or unanswered -> sdo_failed
_MISSED_SDO_TIMEOUT_S = 0.25  # lockstep: the SDO timeout after an unanswered one


class OresatWheel(PeriodicDevice):
    """The OreSat wheel as a ``drivers.base.WheelBackend`` (module docstring).

    ``params``: a validated ``CanBusParams`` (``oresat_params``). ``tach_format``: the tach word the
    speed is quantized to. ``clock``: mission time. ``bus``: a python-can bus to use instead of
    opening one from ``params`` (not shut down by ``stop()``). ``eds_path`` (else ``params.eds``):
    the wheel's EDS, checked by ``load_oresat_eds`` before any bus opens; '' uses the built-in
    dictionary. ``lockstep`` (default: not threaded): SDO answers are awaited up to
    ``lockstep_wait_s`` of wall time (a loaded host stalls threads), else ``sdo_timeout_s``.
    ``boot_timeout_s``: wall-time bound of the wait for the wheel to enter torque control.
    """

    device_name = "oresat-wheel"

    def __init__(self, params: CanBusParams, tach_format: TachFormat, clock: Clock, threaded: bool = True,
                 bus: can.BusABC | None = None, *, eds_path: str | None = None, malformed_limit: int = 5,
                 boot_timeout_s: float = 2.0, sdo_timeout_s: float = 0.02, lockstep: bool | None = None,
                 lockstep_wait_s: float = 2.0, torque_constant_nm_per_a: float = 0.0) -> None:
        self.params = params
        self.tach_format = tach_format
        self.lockstep = (not threaded) if lockstep is None else bool(lockstep)
        self._bus_in = bus
        self._od = dictionary(eds_path if eds_path is not None else params.eds, params.node_id)
        self._boot_timeout_s = float(boot_timeout_s)
        # real time: the larger of sdo_timeout_s and a tenth of the TPDO timeout (a config written for a pty and
        # two processes relaxes the latter); lockstep: lockstep_wait_s, a stalled host's bound
        rt_s = max(sdo_timeout_s, params.tpdo_timeout_s / 10)
        self._sdo_timeout_s = float(lockstep_wait_s if self.lockstep else rt_s)
        self._sdo_timeout_short_s = min(_MISSED_SDO_TIMEOUT_S, self._sdo_timeout_s)
        self.torque_constant_nm_per_a = float(torque_constant_nm_per_a)
        self.counters: dict[str, int] = {k: 0 for k in (
            "tpdo1_rx", "tpdo2_rx", "tpdo_other_rx", "heartbeat_rx", "emcy", "malformed", "sdo_tx", "sdo_errors",
            "setpoints_unchanged", "clamped", "rejected", "commands", "send_errors", "node_frames_rx")}
        self._malformed = _Density(malformed_limit)
        self._lock = threading.RLock()
        self._rx_cond = threading.Condition(self._lock)
        self.fault_history: list[tuple[float, str]] = []
        #: the wheel's other telemetry (TPDO3/TPDO4, TPDO1's procedure result), latest values
        self.telemetry: dict[str, float] = {}
        super().__init__(clock, 1.0 / params.cycle_hz, threaded=threaded)
        self._network: canopen.Network | None = None
        self._bus: can.BusABC | None = None
        self._can_log: _LockedLogger | None = None
        self._stamp: _ClockStamp | None = None
        self.node: Any = None
        self._reset_state()

    def _reset_state(self) -> None:
        self._cycling = False
        self._fault: str | None = None
        self._fault_steps = 0            # what the fault reaction has written: 1 setpoint 0, 2 idle
        self._cmd: WheelCommand | None = None
        self._t_now_s: float | None = None
        self._sample: tuple[float, float, float, int] | None = None      # t_s, rev/s, A, seq
        self._status: tuple[float, int, int, int] | None = None          # t_s, state, result, errors
        self._tpdo2_t_s = 0.0
        self._hb_rx_t_s = 0.0
        self._last_sent: float | None = None       # the float32 setpoint the wheel acknowledged last
        self._sdo_fail_row = 0
        self._sdo_unanswered = self._sdo_fail_unanswered = False
        self._cob_tpdo1 = COB_TPDO[0] + self.params.node_id
        self._cob_tpdo2 = COB_TPDO[1] + self.params.node_id
        self._hb_period_s = HEARTBEAT_PERIOD_S

    # ------------------------------------------------------------------------------------ read-out
    @property
    def fault(self) -> str | None:
        return self._fault

    @property
    def network(self) -> canopen.Network | None:
        return self._network

    @property
    def drive_rate_rad_s(self) -> float:
        """The latest TPDO2 velocity in rad/s, before quantization (0 before the first)."""
        s = self._sample
        return 0.0 if s is None else s[1] * TWO_PI

    @property
    def wheel_state(self) -> int | None:
        """current_state of the latest TPDO1 (None before the first)."""
        s = self._status
        return None if s is None else s[1]

    def _now_s(self) -> float:
        t = self._t_now_s or 0.0
        return max(t, self.clock.now_s())

    def read_tach(self) -> TachSample:
        """The latest TPDO2 speed quantized to the tach word, stamped with the mission time it
        arrived at; held between TPDO2s (same seq); TIMEOUT when older than ``tpdo_timeout_s`` (or none
        yet), ERROR when the latest TPDO1 shows an error word or an error state."""
        with self._lock:
            s, st = self._sample, self._status
            now = self._now_s()
        if s is None:
            return TachSample(now, 0, 0, 0, SampleStatus.TIMEOUT)
        t_s, rev_s, _a, seq = s
        rate = rev_s * TWO_PI
        if not math.isfinite(rate):
            return TachSample(t_s, 0, 0, seq, SampleStatus.ERROR)
        counts, sign = self.tach_format.encode(rate)
        if now - t_s > self.params.tpdo_timeout_s + 1e-9:
            status = SampleStatus.TIMEOUT
        elif st is not None and (st[3] or st[1] in (STATE_SYSTEM_ERROR, STATE_CONTROLLER_ERROR)):
            status = SampleStatus.ERROR
        else:
            status = SampleStatus.OK
        return TachSample(t_s, counts, sign, seq, status)

    def read_drive_torque(self) -> TorqueSample | None:
        """TPDO2's motor current x ``torque_constant_nm_per_a`` (None without a torque constant)."""
        with self._lock:
            s = self._sample
            now = self._now_s()
        if s is None or not self.torque_constant_nm_per_a:
            return None
        status = SampleStatus.TIMEOUT if now - s[0] > self.params.tpdo_timeout_s + 1e-9 else SampleStatus.OK
        return TorqueSample(s[0], s[2] * self.torque_constant_nm_per_a, s[3], status)

    def write_command(self, cmd: WheelCommand) -> None:
        """Hold ``cmd``. Unthreaded and cycling, its setpoint goes out at once (the tick whose tach it
        answers); else with the next cycle."""
        with self._lock:
            self._cmd = cmd
            self.counters["commands"] += 1
            now = self._t_now_s
            send = not self.threaded and self._cycling and now is not None and self._fault is None
        if send and now is not None:
            self._send_setpoint(self._torque_for(now))

    def wait_node_frames(self, n: int, timeout_s: float = 2.0) -> bool:
        """Lockstep: wait (at most ``timeout_s`` of wall time) until ``n`` frames from the node have been
        received (counter ``node_frames_rx``: TPDOs, heartbeats, EMCYs; not SDO answers)."""
        deadline = time.monotonic() + timeout_s
        with self._rx_cond:
            while self.counters["node_frames_rx"] < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._rx_cond.wait(left)
        return True

    # ------------------------------------------------------------------------------------ lifecycle
    def _open(self) -> None:
        self._reset_state()
        try:
            self._open_bus()
            self._boot()
        except Exception as e:
            self._close_bus()
            if isinstance(e, DriverError):
                raise
            raise DriverError(f"OreSat wheel boot failed: {e}") from e
        self._cycling = True

    def _close(self) -> None:
        """Setpoint 0, then idle; the node stays operational (its TPDOs go on); the bus is released."""
        self._cycling = False
        try:
            if self._network is not None:
                self._sdo_write(SIGNALS, 1, encode_setpoint(0.0), required=False)
                self._sdo_write(REQUESTED, 1, bytes([STATE_IDLE]), required=False)
        except Exception as e:       # stop() must not raise
            log.warning("OreSat wheel stop: %s", e)
        self._close_bus()

    def cycle_once(self, t_s: float) -> None:
        if not self._cycling:
            raise DriverError("OreSat wheel not started")
        super().cycle_once(float(t_s))

    def _open_bus(self) -> None:
        p = self.params
        self._bus = self._bus_in if self._bus_in is not None else open_can_bus(p)
        net = _MasterNetwork(self._bus)
        net.listeners.append(_Listener(self))
        if p.can_log_path:              # the raw CAN log, as the CiA 402 driver writes it
            self._stamp = _ClockStamp(self.clock) if self.lockstep else None
            self._can_log = _LockedLogger(p.can_log_path, self._stamp)
            net.listeners.append(self._can_log)
            net.tx_listener = self._can_log
        self.node = canopen.RemoteNode(p.node_id, self._od)
        net.add_node(self.node)
        # heartbeat and EMCY are parsed here with length checks (canopen's handlers raise on short frames)
        net.unsubscribe(C.COB_HEARTBEAT + p.node_id, self.node.nmt.on_heartbeat)
        net.unsubscribe(C.COB_EMCY + p.node_id, self.node.emcy.on_emcy)
        self._network = net
        net.connect()

    def _close_bus(self) -> None:
        close_master_bus(self)

    # ------------------------------------------------------------------------------------ SDO
    def _sdo_read(self, index: int, sub: int, fmt: str) -> Any:
        try:
            data = self.node.sdo.upload(index, sub)
        except SdoAbortedError as e:
            self.counters["sdo_errors"] += 1
            raise _Aborted(index, sub, e.code) from e
        except (SdoCommunicationError, can.CanError) as e:
            self.counters["sdo_errors"] += 1
            raise DriverError(f"OreSat wheel node 0x{self.params.node_id:02X}: SDO read 0x{index:04X}:{sub:02X} "
                              f"failed: {e}") from e
        size = struct.calcsize(fmt)
        if len(data) < size:
            raise DriverError(f"OreSat wheel node 0x{self.params.node_id:02X}: 0x{index:04X}:{sub:02X} answered "
                              f"{len(data)} bytes, expected {size}: not the OreSat wheel's dictionary")
        return struct.unpack(fmt, data[:size])[0]

    def _sdo_write(self, index: int, sub: int, data: bytes, required: bool = True,
                   timeout_s: float | None = None) -> bool:
        sdo = self.node.sdo
        sdo.RESPONSE_TIMEOUT = self._sdo_timeout_s if timeout_s is None else timeout_s
        try:
            self.counters["sdo_tx"] += 1
            sdo.download(index, sub, data)
            return True
        except (SdoAbortedError, SdoCommunicationError, can.CanError, RuntimeError, OSError) as e:
            self.counters["sdo_errors"] += 1
            self._sdo_unanswered = isinstance(e, SdoCommunicationError)
            if required:
                raise DriverError(f"OreSat wheel node 0x{self.params.node_id:02X}: SDO write 0x{index:04X}:{sub:02X} "
                                  f"failed: {e}") from e
            log.warning("OreSat wheel: SDO write 0x%04X:%02X failed: %s", index, sub, e)
            return False

    # ------------------------------------------------------------------------------------ boot
    def _boot(self) -> None:
        p = self.params
        nid = p.node_id
        self.node.sdo.RESPONSE_TIMEOUT = self._sdo_timeout_s if self.lockstep else max(self._sdo_timeout_s, 0.1)
        try:
            dtype = self._sdo_read(C.DEVICE_TYPE, 0, "<I")
        except _Aborted as e:
            raise DriverError(f"OreSat wheel node 0x{nid:02X}: device type 0x1000 refused ({e}): not a CANopen "
                              "device as the OreSat wheel is") from None
        what = (f"a CiA {DEVICE_TYPE_CIA402} drive (device type 0x{dtype:08X}; use can.profile: cia402)"
                if dtype & 0xFFFF == DEVICE_TYPE_CIA402 else f"device type 0x{dtype:08X}")
        try:
            state = self._sdo_read(CTRL_STAT, 1, "<B")
            errors = self._sdo_read(CTRL_STAT, 3, "<I")
            self._sdo_read(MOTOR, 1, "<f")
            cob1 = self._sdo_read(0x1800, 1, "<I")
            cob2 = self._sdo_read(0x1801, 1, "<I")
            map2 = self._sdo_read(0x1A01, 1, "<I")
            map1 = self._sdo_read(0x1A00, 3, "<I")
        except _Aborted as e:
            raise DriverError(f"node 0x{nid:02X} is not an OreSat reaction wheel: it has no 0x{e.index:04X}:"
                              f"{e.sub:02X} ({e}); it is {what}") from None
        if dtype != 0:
            raise DriverError(f"node 0x{nid:02X} is not an OreSat reaction wheel: {what}, the wheel's is 0")
        if map2 != TPDO2_MAPPING[0] or map1 != TPDO1_MAPPING[2]:
            raise DriverError(f"node 0x{nid:02X}: TPDO2 maps 0x{map2:08X} first and TPDO1 0x{map1:08X} third, the "
                              f"OreSat wheel's are 0x{TPDO2_MAPPING[0]:08X} (velocity, float32) and "
                              f"0x{TPDO1_MAPPING[2]:08X} (errors)")
        for k, cob in ((1, cob1), (2, cob2)):
            if cob & 0x80000000:
                raise DriverError(f"node 0x{nid:02X}: TPDO{k} is disabled (COB-ID 0x{cob:08X}): the driver needs it")
        self._cob_tpdo1, self._cob_tpdo2 = cob1 & 0x7FF, cob2 & 0x7FF
        for k, cob in ((1, self._cob_tpdo1), (2, self._cob_tpdo2)):
            if cob != COB_TPDO[k - 1] + nid:
                log.warning("OreSat wheel: TPDO%d on COB-ID 0x%03X, not 0x%03X (node 0x%02X): a dictionary of "
                            "another wheel?", k, cob, COB_TPDO[k - 1] + nid, nid)
        try:
            hb_ms = self._sdo_read(C.HEARTBEAT_PRODUCER, 0, "<H")
        except _Aborted:
            hb_ms = 0
        if hb_ms == 0:
            raise DriverError(f"node 0x{nid:02X}: heartbeat producer 0x1017 is 0 (off): the driver supervises it")
        self._hb_period_s = hb_ms / 1000.0
        if p.heartbeat_timeout_s <= self._hb_period_s:
            raise DriverError(f"can.heartbeat_timeout_s {p.heartbeat_timeout_s:g} s is not beyond the wheel's "
                              f"heartbeat period {self._hb_period_s:g} s (0x1017 = {hb_ms} ms)")
        if errors or state in (STATE_SYSTEM_ERROR, STATE_CONTROLLER_ERROR):
            log.warning("OreSat wheel: %s at boot, errors 0x%08X (%s): clearing them", state_name(state), errors,
                        error_names(errors))
            self._sdo_write(REQUESTED, 1, bytes([STATE_CLEAR_ERRORS]))
            state, errors = self._wait_state(lambda s, e: s == STATE_IDLE and not e, "idle with no errors")
        assert self._network is not None                                        # opened above
        self._network.send_message(C.COB_NMT, C.encode_nmt(C.NMT_START, nid))     # TPDOs flow from here
        try:
            self.node.sdo.download(REQUESTED, 1, bytes([STATE_TORQUE_CONTROL]))
        except SdoAbortedError as e:
            raise DriverError(f"OreSat wheel node 0x{nid:02X} refused torque control (0x4004:01 = 4): {e}"
                              + (" (no valid encoder calibration?)" if e.code == 0x08000022 else "")) from None
        except SdoCommunicationError as e:
            raise DriverError(f"OreSat wheel node 0x{nid:02X}: requesting torque control: {e}") from None
        self._wait_state(lambda s, e: s == STATE_TORQUE_CONTROL, "torque control")
        # the wheel applies a setpoint only when it differs from the last one it saw: a value apart first
        self._sdo_write(SIGNALS, 1, encode_setpoint(NUDGE_NM))
        self._sdo_write(SIGNALS, 1, encode_setpoint(0.0))
        self._last_sent = 0.0
        log.info("OreSat wheel node 0x%02X in torque control (TPDO1 0x%03X, TPDO2 0x%03X, heartbeat %d ms)",
                 nid, self._cob_tpdo1, self._cob_tpdo2, hb_ms)

    def _wait_state(self, ok, what: str) -> tuple[int, int]:
        deadline = time.monotonic() + self._boot_timeout_s
        while True:
            state = self._sdo_read(CTRL_STAT, 1, "<B")
            errors = self._sdo_read(CTRL_STAT, 3, "<I")
            if ok(state, errors):
                return state, errors
            if time.monotonic() >= deadline:
                raise DriverError(f"OreSat wheel node 0x{self.params.node_id:02X} did not reach {what} within "
                                  f"{self._boot_timeout_s:g} s (state {state_name(state)}, errors 0x{errors:08X} "
                                  f"{error_names(errors)})")
            time.sleep(0.005)

    # ------------------------------------------------------------------------------------ cycle
    def _torque_for(self, t_s: float) -> float | None:
        """The setpoint (N-m) of mission time ``t_s``: the command plus its electronics dither, clamped;
        None for a fault (the fault reaction writes its own)."""
        if self._fault is not None:
            return None
        cmd = self._cmd
        if cmd is None or not cmd.enable:
            return 0.0
        torque = cmd.torque_nm + cmd.electronics_dither_nm(t_s)
        if not math.isfinite(torque):
            self.counters["rejected"] += 1
            return 0.0
        lim = self.params.torque_limit_nm
        if abs(torque) > lim:
            self.counters["clamped"] += 1
            torque = math.copysign(lim, torque)
        v = f32(torque)
        return max(-lim, min(lim, v)) if abs(v) > lim else v       # rounding must not cross the limit

    def _send_setpoint(self, torque: float | None) -> None:
        if torque is None:
            return
        v = f32(torque)
        if self._last_sent is not None and v == self._last_sent:      # -0.0 == 0.0, as on the wheel
            self.counters["setpoints_unchanged"] += 1
            return
        short = self._sdo_fail_row > 0
        ok = self._sdo_write(SIGNALS, 1, struct.pack("<f", v), required=False,
                             timeout_s=self._sdo_timeout_short_s if short else None)
        with self._lock:
            if ok:
                self._last_sent = v
                self._sdo_fail_row = 0
                return
            self._sdo_fail_unanswered = self._sdo_unanswered and (self._sdo_fail_row == 0 or self._sdo_fail_unanswered)
            self._sdo_fail_row += 1
            if self._sdo_fail_row >= _SDO_FAIL_LIMIT:
                # no answer at all: the wheel is gone (silent); answered with aborts: it refuses them
                self._set_fault("silent" if self._sdo_fail_unanswered else "sdo_failed")

    def _cycle(self, t_s: float) -> None:
        if self._stamp is not None:
            self._stamp.mark(t_s)
        with self._lock:
            if self._t_now_s is None:
                self._tpdo2_t_s = self._hb_rx_t_s = t_s      # supervision starts with the first cycle
            self._t_now_s = t_s
            self._supervise(t_s)
            fault = self._fault is not None
            step = self._fault_steps
            if fault and step < 2:
                self._fault_steps += 1
            torque = self._torque_for(t_s)
        if fault:
            if step == 0:
                self._sdo_write(SIGNALS, 1, encode_setpoint(0.0), required=False, timeout_s=self._sdo_timeout_short_s)
            elif step == 1:
                self._sdo_write(REQUESTED, 1, bytes([STATE_IDLE]), required=False,
                                timeout_s=self._sdo_timeout_short_s)
            return
        self._send_setpoint(torque)

    def _supervise(self, t_s: float) -> None:
        p = self.params
        if t_s - self._hb_rx_t_s > p.heartbeat_timeout_s + 1e-9:
            self._set_fault("heartbeat_lost")
        if t_s - self._tpdo2_t_s > p.tpdo_timeout_s + 1e-9:
            self._set_fault("tpdo_timeout")

    def _set_fault(self, reason: str, detail: str = "") -> bool:
        t = self._t_now_s if self._t_now_s is not None else 0.0
        if self._fault is not None and any(r == reason for _, r in self.fault_history):
            return False
        self.fault_history.append((t, reason))
        del self.fault_history[:-20]
        if self._fault is None:
            self._fault = reason
            self._fault_steps = 0
            log.error("OreSat wheel fault at t=%.3f s: %s%s (setpoint 0, then idle)", t, reason,
                      f": {detail}" if detail else "")
            return True
        return False

    # ------------------------------------------------------------------------------------ reception
    def _on_bus_error(self, exc: Exception) -> None:
        n = self.counters.get("bus_errors", 0) + 1
        self.counters["bus_errors"] = n
        if n == 1:
            log.warning("CAN bus receive failed: %s", exc)
        with self._lock:
            self._set_fault("bus_error")
        time.sleep(0.1)

    def _malformed_frame(self, what: str, data: bytes) -> None:
        self.counters["malformed"] += 1
        log.warning("OreSat wheel: malformed %s frame (%d bytes: %s)", what, len(data), bytes(data).hex())
        if self._malformed.add(self._t_now_s or 0.0):
            self._set_fault("malformed_frames")

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return
        cob, data = msg.arbitration_id, bytes(msg.data)
        nid = self.params.node_id
        if cob == C.COB_SDO_TX + nid:
            return                                        # canopen's SDO client has it
        with self._rx_cond:
            if cob == self._cob_tpdo1:
                self._on_tpdo1(data)
            elif cob == self._cob_tpdo2:
                self._on_tpdo2(data)
            elif cob == COB_TPDO[2] + nid or cob == COB_TPDO[3] + nid:
                self._on_tpdo_other(cob - nid, data)
            elif cob == C.COB_HEARTBEAT + nid:
                self._on_heartbeat(data)
            elif cob == C.COB_EMCY + nid:
                self._on_emcy(data)
            else:
                return                                    # another node on the bus
            self.counters["node_frames_rx"] += 1
            self._rx_cond.notify_all()

    def _on_tpdo1(self, data: bytes) -> None:
        try:
            state, result, errors = decode_tpdo1(data)
        except ValueError:
            self._malformed_frame("TPDO1", data)
            return
        self.counters["tpdo1_rx"] += 1
        self._status = (self._now_s(), state, result, errors)
        self.telemetry["procedure_result"] = result
        if not self._cycling:
            return
        if errors:
            self._set_fault("wheel_error", f"error word 0x{errors:08X} ({error_names(errors)})")
        elif state != STATE_TORQUE_CONTROL:
            self._set_fault("wheel_state", f"the wheel is in {state_name(state)}, not torque control")

    def _on_tpdo2(self, data: bytes) -> None:
        try:
            rev_s, amps = decode_tpdo2(data)
        except ValueError:
            self._malformed_frame("TPDO2", data)
            return
        if not (math.isfinite(rev_s) and math.isfinite(amps)):
            self._malformed_frame("TPDO2 (not finite)", data)
            return
        self.counters["tpdo2_rx"] += 1
        now = self._now_s()
        seq = self._sample[3] + 1 if self._sample is not None else 1
        self._sample = (now, rev_s, amps, seq)
        self._tpdo2_t_s = now
        self.telemetry["speed"] = rev_s * TWO_PI
        self.telemetry["motor_current_a"] = amps

    def _on_tpdo_other(self, base: int, data: bytes) -> None:
        fmt, names, scale = ((TPDO3, ("bus_voltage_v", "bus_current_a"), 1.0) if base == COB_TPDO[2] else
                             (TPDO4, ("temp_1_degc", "temp_2_degc", "temp_3_degc"), 0.01))
        if len(data) != fmt.size:
            self._malformed_frame(f"TPDO{base // 0x100}", data)
            return
        self.counters["tpdo_other_rx"] += 1
        for name, v in zip(names, fmt.unpack(data), strict=True):
            self.telemetry[name] = v * scale

    def _on_heartbeat(self, data: bytes) -> None:
        if len(data) != C.HEARTBEAT_DLC:
            self._malformed_frame("heartbeat", data)
            return
        self.counters["heartbeat_rx"] += 1
        self._hb_rx_t_s = self._now_s()
        state = data[0] & C.HEARTBEAT_STATE_MASK
        if not self._cycling:
            return
        if state == C.NMT_BOOTUP:
            self._set_fault("wheel_reset", "a boot-up frame: the wheel rebooted")
        elif state != C.NMT_OPERATIONAL:
            self._set_fault("wheel_not_operational", f"heartbeat shows NMT {C.NMT_STATE_NAMES.get(state, state)}")

    def _on_emcy(self, data: bytes) -> None:
        if len(data) != C.EMCY_DLC:
            self._malformed_frame("EMCY", data)
            return
        self.counters["emcy"] += 1
        code = data[0] | data[1] << 8
        mask = struct.unpack_from("<I", data, 4)[0]
        if self._cycling and code != C.EMCY_ERROR_RESET:
            self._set_fault("wheel_error", f"EMCY 0x{code:04X}, error word 0x{mask:08X} ({error_names(mask)})")


class _Aborted(DriverError):
    """An SDO the node aborted (the object missing, most often): where and the abort code."""

    def __init__(self, index: int, sub: int, code: int) -> None:
        super().__init__(f"SDO abort 0x{code:08X}")
        self.index, self.sub, self.code = index, sub, code
