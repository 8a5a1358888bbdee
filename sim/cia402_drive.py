"""A simulated CiA 402 reaction wheel torque drive on a CANopen bus.

``SimCia402Drive`` is a canopen ``LocalNode`` (object dictionary from
``configs/rwdither_drive.eds``) that speaks the drive's own protocol on the bus it is given
(python-can ``virtual`` in tests, the emulator's internal bus behind an SLCAN pty):

* SDO server (canopen), with write hooks for controlword, mode of operation, PDO parameters,
  heartbeat producer/consumer and cycle period.
* NMT slave: the drive runs NMT itself (boot-up, pre-operational, operational, stopped, resets)
  so that its heartbeat can follow the drive's own time base (see below).
* CiA 402 state machine on every controlword write (SDO or RPDO); fault reset on the rising
  edge of bit 7; torque only in OPERATION ENABLED and modes 10 (cst) or 4 (tq).
* RPDO1 reception through ``node.rpdo`` callbacks, copying the received data into the object
  dictionary (canopen 2.x ``LocalNode`` does not); synchronous RPDOs (transmission type
  0..240) are applied at the next SYNC, as CiA 301 prescribes.
* On each SYNC: advance the Dahl wheel (``sim.wheel.WheelModel``) over the drive period that
  just ended with the torque latched at the previous SYNC, apply the pending RPDO, latch the
  torque for the coming period, send the heartbeat if due, then send TPDO1 (``LocalNode`` does
  not send TPDOs on SYNC).

Time base. The drive's time is ``sync_count * period_s`` where ``period_s`` is the
communication cycle period 0x1006 (written by the master at boot; ``1 / cycle_hz`` until then).
With ``heartbeat_clock="sync"`` (default) the heartbeat producer and the heartbeat consumer of
the master run on this time, which makes lockstep runs repeat exactly; the emulator uses
``heartbeat_clock="wall"`` so the heartbeat continues while the bench master is silent. Without
SYNC the wheel does not advance: the plant lives on the drive's time.

Fault injection (immediate, or at a drive time with ``schedule``): ``stop_heartbeat``,
``emit_emcy``, ``stop_tpdo``, ``enter_fault``, ``send_malformed``, ``drop_to_switched_on``.
"""
from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError
from rwdither.drivers import cia402 as C
from rwdither.drivers.cia402 import default_eds_path
from rwdither.fsw.config import WheelParams
from rwdither.sim.canopen_node import EmulatedNode
from rwdither.sim.wheel import WheelModel

log = logging.getLogger(__name__)

#: Value range of the integer data types (CiA 301 data type codes).
_RANGES = {0x02: (-128, 127), 0x03: (-32768, 32767), 0x04: (C.INT32_MIN, C.INT32_MAX),
           0x05: (0, 0xFF), 0x06: (0, 0xFFFF), 0x07: (0, 0xFFFFFFFF)}


class SimCia402Drive(EmulatedNode):
    """A CiA 402 torque drive with a Dahl-friction wheel behind it.

    ``network_or_bus``: a connected ``canopen.Network`` (shared; the drive only adds its node)
    or a python-can bus (the drive makes its own ``Network`` on it; the bus stays the caller's).
    ``cycle_hz``: the drive period until the master writes 0x1006. ``wheel_dt_s``: integration
    step of the wheel model (a divisor of the drive period). Velocity actual 0x606C is reported
    in ``velocity_unit`` x ``velocity_scale`` (see ``drivers.cia402.velocity_raw_per_rad_s``).
    ``rated_torque_nm`` (0x6076) defaults to the wheel's motor torque limit; a dictionary
    without 0x6076 but with 0x6075 shows the rated current ``rated / torque_constant_nm_per_a``.
    ``eds_path``: any CiA 402 EDS, read by ``drivers.cia402.load_eds`` (``EdsError`` for one that
    cannot be read or lacks what the drive uses; an ``ObjectDictionary`` it returned is taken as
    is); the drive presents it with its default values (PDO defaults included) and uses 0x60A9
    (SI unit velocity) for 0x606C where the EDS has it.
    RPDO deadline monitoring (CiA 301): armed by the first RPDO received in OPERATION ENABLED;
    the timeout is the RPDO's event timer (0x1400 sub 5, ms) where set, else
    ``rpdo_miss_limit`` SYNCs (0: off); a miss faults the drive (EMCY 0x8250).
    """

    _nmt: int                       # set by EmulatedNode (declared here for the type checker)
    kind = "drive"

    def __init__(self, network_or_bus: canopen.Network | can.BusABC, node_id: int,
                 wheel_params: WheelParams, eds_path: str | canopen.ObjectDictionary | None = None,
                 cycle_hz: float = 100.0, *,
                 rate_rad_s: float = 0.0, wheel_dt_s: float = 1e-3, velocity_unit: str = "rpm",
                 velocity_scale: float = 100.0, rated_torque_nm: float | None = None,
                 heartbeat_clock: str = "sync", rpdo_miss_limit: int = 5,
                 torque_constant_nm_per_a: float = 0.1) -> None:
        C.velocity_raw_per_rad_s(velocity_unit, velocity_scale)  # validates
        od = eds_path if isinstance(eds_path, canopen.ObjectDictionary) else \
            C.load_eds(eds_path or default_eds_path(), int(node_id))      # EdsError before the bus is touched
        super().__init__(network_or_bus, node_id, canopen.LocalNode(int(node_id), od),
                         heartbeat_clock=heartbeat_clock,
                         counters=("rpdo_rx", "rpdo_missed", "state_changes", "rpdo_long", "sdo_dropped"))
        self.params = wheel_params
        self.velocity_unit = velocity_unit
        self.velocity_scale = float(velocity_scale)
        self.rpdo_miss_limit = int(rpdo_miss_limit)
        self._default_period_s = 1.0 / float(cycle_hz)
        self.torque_constant_nm_per_a = float(torque_constant_nm_per_a)
        self._wheel_dt_s = float(wheel_dt_s)
        # Compile (or load) the wheel kernel now, not on the first SYNC: a first SYNC answered
        # seconds late would look like a dead drive to the master.
        WheelModel(wheel_params, 0.0, wheel_dt_s).advance(wheel_dt_s, 0.0)
        self.wheel = WheelModel(wheel_params, rate_rad_s, wheel_dt_s)

        self._od_dict = self.node.object_dictionary
        si = self._load(C.SI_UNIT_VELOCITY, default=None) if self._has(C.SI_UNIT_VELOCITY) else None
        unit = C.velocity_unit_from_si(si) if si is not None else None
        if unit is not None:
            self.velocity_unit, self.velocity_scale = unit
        self.node.add_write_callback(self._on_write)

        self._state = C.State.SWITCH_ON_DISABLED
        self._cw = 0
        self._sync_count = 0
        self._drive_t_s = 0.0
        self._applied_nm = 0.0
        self._demand_pm = 0
        self._limited = False
        self._pending_rpdo: list[tuple[Any, bytes]] = []
        self._syncs_since_rpdo = 0
        self._rpdo_t_s: float | None = None     # drive time of the last RPDO (None: monitoring not armed)
        self._rpdo_subs: list[tuple[int, Any]] = []
        self._rpdo_cb_added: set[int] = set()
        self._tpdo_last: dict[int, tuple[bytes, float]] = {}
        self._pdo_dirty = True
        self._hb_last_t_s = -1e300
        self._consumer_node: int | None = None
        self._consumer_time_s = 0.0
        self._consumer_last_s: float | None = None
        self._schedule: list[tuple[float, Callable[..., Any], tuple]] = []
        self._in_sync = False
        self._after_sync: list[Callable[[], None]] = []
        self._speed_limited = False       # the speed limit took the torque of the period that ended

        self._rated_nm = float(wheel_params.motor_torque_limit_nm if rated_torque_nm is None else rated_torque_nm)
        self._init_objects()
        # The SDO server answers only outside NMT STOPPED (CiA 301): its handler is wrapped.
        self._sdo_request = self.node.sdo.on_request

    def _init_objects(self) -> None:
        """What the drive holds beyond its EDS defaults (power-on, and after an NMT reset node)."""
        if self._has(C.RATED_TORQUE):
            self._store(C.RATED_TORQUE, int(round(self._rated_nm * 1000.0)))
        elif self._has(C.RATED_CURRENT) and self.torque_constant_nm_per_a > 0:
            self._store(C.RATED_CURRENT, int(round(self._rated_nm / self.torque_constant_nm_per_a * 1000.0)))
        if self._has(C.CYCLE_PERIOD):
            self._store(C.CYCLE_PERIOD, int(round(self._default_period_s * 1e6)))
        if self._has(C.MODES_OF_OPERATION_DISPLAY):
            self._store(C.MODES_OF_OPERATION_DISPLAY, self._load(C.MODES_OF_OPERATION, default=0))
        for index in (C.ERROR_CODE, C.ERROR_REGISTER, C.VELOCITY_ACTUAL, C.TORQUE_ACTUAL, C.TORQUE_DEMAND,
                      C.TARGET_TORQUE, C.CONTROLWORD):
            if self._has(index) and self._od(index).default is None:
                self._store(index, 0)
        if self._has(C.STATUSWORD):
            self._store(C.STATUSWORD, self._statusword())

    # ----------------------------------------------------------------------------------------
    # lifecycle
    # ----------------------------------------------------------------------------------------
    def _subscriptions(self) -> list:
        # the SDO server answers only outside NMT STOPPED: its handler is wrapped (_on_sdo_request)
        return super()._subscriptions() + [(C.COB_SDO_RX + self.node_id, self._on_sdo_request)]

    def _on_join(self) -> None:
        self.network.unsubscribe(C.COB_SDO_RX + self.node_id, self._sdo_request)

    def _on_stop(self) -> None:
        self._unsubscribe_consumer()
        self._unsubscribe_rpdos()
        self.network.subscribe(C.COB_SDO_RX + self.node_id, self._sdo_request)

    # ----------------------------------------------------------------------------------------
    # state read-out
    # ----------------------------------------------------------------------------------------
    @property
    def state(self) -> C.State:
        return self._state

    @property
    def drive_t_s(self) -> float:
        """The drive's time: SYNC count x drive period."""
        return self._drive_t_s

    @property
    def applied_torque_nm(self) -> float:
        """Motor torque setpoint latched for the current drive period (0 unless enabled)."""
        return self._applied_nm

    @property
    def period_s(self) -> float:
        us = self._load(C.CYCLE_PERIOD)
        return us * 1e-6 if us > 0 else self._default_period_s

    @property
    def rated_torque_nm(self) -> float:
        return self._rated_nm

    @property
    def torque_mode(self) -> str:
        """The ``can.mode`` a bench configures for this drive: cst where its 0x6502 offers it, else tq."""
        return C.offered_torque_mode(self._load(C.SUPPORTED_DRIVE_MODES, default=C.SUPPORTED_MODES_BITS))

    # ----------------------------------------------------------------------------------------
    # fault injection
    # ----------------------------------------------------------------------------------------
    def schedule(self, at_t_s: float, action: Callable[..., Any] | str, *args: Any) -> None:
        """Run ``action(*args)`` at the first SYNC at which drive time >= ``at_t_s``.

        ``action`` may be a method name of this class (``"enter_fault"``) or a callable.
        """
        fn = getattr(self, action) if isinstance(action, str) else action
        with self._lock:
            self._schedule.append((float(at_t_s), fn, args))
            self._schedule.sort(key=lambda e: e[0])

    def emit_emcy(self, code: int, register: int | None = None, data: bytes = b"") -> None:
        """Send an EMCY (error register defaults to generic error, bit 0)."""
        reg = C.ERR_REG_GENERIC if register is None else register
        with self._lock:
            self._store(C.ERROR_REGISTER, reg & 0xFF)
            self._send_emcy(code, reg, data)

    def enter_fault(self, code: int = C.EMCY_GENERIC, emcy: bool = True) -> None:
        """Go to FAULT now (torque off), set 0x603F = ``code``, and send the EMCY unless told not to."""
        with self._lock:
            self._store(C.ERROR_CODE, code & 0xFFFF)
            self._store(C.ERROR_REGISTER, C.ERR_REG_GENERIC)
            self._set_state(C.State.FAULT)
            if emcy:
                self._send_emcy(code, C.ERR_REG_GENERIC, b"")

    def drop_to_switched_on(self) -> None:
        """Leave OPERATION ENABLED for SWITCHED ON by itself (an internal disable operation: torque off)
        between two SYNCs: now, or, run by ``schedule``, right after this SYNC's TPDO. The master's next
        cyclic ENABLE OPERATION puts it back before the TPDO of the next SYNC, so its statusword never
        shows the drop; the period's torque actual (0) does."""
        with self._lock:
            if self._in_sync:
                self._after_sync.append(self.drop_to_switched_on)
            elif self._state == C.State.OPERATION_ENABLED:
                log.info("drive %d: drops to SWITCHED ON (injected)", self.node_id)
                self._set_state(C.State.SWITCHED_ON)

    def _malformed_frames(self) -> dict[str, tuple[int, bytes]]:
        """``send_malformed`` kinds: ``tpdo_dlc`` (TPDO1 COB-ID with 3 bytes), ``emcy_dlc`` (EMCY with
        2 bytes), ``heartbeat_dlc`` (heartbeat with no data)."""
        return {"tpdo_dlc": (C.COB_TPDO1 + self.node_id, b"\x37\x00\x00"), **super()._malformed_frames()}

    # ----------------------------------------------------------------------------------------
    # object dictionary helpers
    # ----------------------------------------------------------------------------------------
    def _has(self, index: int, sub: int | None = None) -> bool:
        od = self.node.object_dictionary
        if index not in od:
            return False
        obj = od[index]
        return sub is None or isinstance(obj, canopen.objectdictionary.ODVariable) or sub in obj

    def _od(self, index: int, sub: int = 0):
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
        return obj

    def _store(self, index: int, value: int, sub: int = 0) -> None:
        """Store ``value`` (saturated to the object's data type); an object the EDS lacks is skipped."""
        if not self._has(index, sub):
            return
        od = self._od(index, sub)
        lo, hi = _RANGES.get(od.data_type, (None, None))
        if lo is not None:
            value = max(lo, min(hi, int(value)))
        key = sub if not isinstance(self.node.object_dictionary[index], canopen.objectdictionary.ODVariable) \
            else od.subindex
        self.node.data_store.setdefault(index, {})[key] = od.encode_raw(value)

    def _load(self, index: int, sub: int = 0, default: Any = 0) -> Any:
        if not self._has(index, sub):
            return default
        od = self._od(index, sub)
        try:
            return od.decode_raw(self.node.get_data(index, od.subindex if isinstance(
                self.node.object_dictionary[index], canopen.objectdictionary.ODVariable) else sub))
        except SdoAbortedError:         # no value and no default in the EDS
            return default

    def _send_emcy(self, code: int, register: int, data: bytes) -> None:
        cob = self._load(C.COB_ID_EMCY, default=C.COB_EMCY + self.node_id) & 0x7FF
        self._send(cob, C.encode_emcy(code, register, data))
        self.counters["emcy_tx"] += 1
        log.info("drive %d: EMCY 0x%04X (%s)", self.node_id, code, C.emcy_name(code))

    def _statusword(self) -> int:
        sw = C.STATE_STATUSWORD[self._state] | C.SW_REMOTE
        if self._limited or self._speed_limited:
            sw |= C.SW_INTERNAL_LIMIT
        enabled = self._state == C.State.OPERATION_ENABLED
        mode = self._load(C.MODES_OF_OPERATION_DISPLAY)
        if enabled and mode == C.MODE_PROFILE_TORQUE and self._demand_pm == self._load(C.TARGET_TORQUE):
            sw |= C.SW_TARGET_REACHED
        if enabled and mode == C.MODE_CYCLIC_SYNC_TORQUE and self._follows_sync():
            sw |= C.SW_FOLLOWS_COMMAND
        return sw

    def _follows_sync(self) -> bool:
        """cst: the drive follows the command when its interpolation period 0x60C2 is the SYNC
        period (a drive without 0x60C2 runs on the SYNC)."""
        if not self._has(C.INTERPOLATION_PERIOD, 1):
            return True
        exp = self._load(C.INTERPOLATION_PERIOD, 2, default=-3)
        ip = self._load(C.INTERPOLATION_PERIOD, 1) * 10.0 ** exp
        return abs(ip - self.period_s) <= 0.01 * self.period_s

    def _quick_stop_option(self) -> int:
        return self._load(C.QUICK_STOP_OPTION, default=2)

    def _set_state(self, new: C.State) -> None:
        if new == self._state:
            return
        log.info("drive %d: %s -> %s", self.node_id, C.state_name(self._state), C.state_name(new))
        self.counters["state_changes"] += 1
        self._state = new
        if new != C.State.OPERATION_ENABLED:
            # The power stage is off outside OPERATION ENABLED: no torque from this instant.
            self._applied_nm = 0.0
            self._demand_pm = 0
        if new == C.State.OPERATION_ENABLED:
            self._syncs_since_rpdo = 0
            self._rpdo_t_s = None
        self._store(C.STATUSWORD, self._statusword())

    # ----------------------------------------------------------------------------------------
    # SDO write hooks (called before canopen stores the value)
    # ----------------------------------------------------------------------------------------
    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        # A value outside the LowLimit/HighLimit its dictionary gives is refused, as drives do.
        if od.data_type in canopen.objectdictionary.INTEGER_TYPES and (od.min is not None or od.max is not None):
            value = od.decode_raw(bytes(data))
            if od.max is not None and value > od.max:
                raise SdoAbortedError(C.SDO_ABORT_VALUE_TOO_HIGH)
            if od.min is not None and value < od.min:
                raise SdoAbortedError(C.SDO_ABORT_VALUE_TOO_LOW)
        with self._lock:
            if index == C.CONTROLWORD:
                cw, = struct.unpack("<H", bytes(data))
                self._apply_controlword(cw)
            elif index == C.MODES_OF_OPERATION:
                mode, = struct.unpack("<b", bytes(data))
                supported = self._load(C.SUPPORTED_DRIVE_MODES, default=C.SUPPORTED_MODES_BITS)
                torque = mode in C.MODE_SUPPORT_BIT and supported >> C.MODE_SUPPORT_BIT[mode] & 1
                if not (mode == C.MODE_NONE or torque):
                    raise SdoAbortedError(C.SDO_ABORT_VALUE_RANGE)
                # CiA 402 allows a mode change in any state, OPERATION ENABLED included.
                self._store(C.MODES_OF_OPERATION_DISPLAY, mode)
            elif index == C.CYCLE_PERIOD:
                us, = struct.unpack("<I", bytes(data))
                if us != 0 and us < 1000:
                    raise SdoAbortedError(C.SDO_ABORT_VALUE_RANGE)
            elif index == C.HEARTBEAT_CONSUMER and subindex == 1:
                val, = struct.unpack("<I", bytes(data))
                self._configure_consumer(*C.decode_heartbeat_consumer_entry(val))
            elif C.PDO_PARAMETERS_FIRST <= index <= C.PDO_PARAMETERS_LAST:
                self._pdo_dirty = True

    def _apply_controlword(self, cw: int) -> None:
        prev = self._cw
        self._cw = cw
        new = C.next_state(self._state, prev, cw)
        qs = self._quick_stop_option()
        if self._state == C.State.QUICK_STOP_ACTIVE and new == C.State.OPERATION_ENABLED and not 5 <= qs <= 8:
            new = self._state              # transition 16 only with quick stop options 5..8
        if new == C.State.QUICK_STOP_ACTIVE and qs == 0:
            new = C.State.SWITCH_ON_DISABLED    # option 0: disable drive function at once
        self._set_state(new)
        if C.fault_reset_edge(prev, cw) and self._state == C.State.SWITCH_ON_DISABLED:
            if self._load(C.ERROR_CODE):
                self._store(C.ERROR_CODE, 0)
                self._store(C.ERROR_REGISTER, 0)
                self._send_emcy(C.EMCY_ERROR_RESET, 0, b"")

    # ----------------------------------------------------------------------------------------
    # NMT and heartbeat
    # ----------------------------------------------------------------------------------------
    def _on_nmt_reset(self, cmd: int) -> None:
        self._leave_operational()
        self._pending_rpdo = []
        self._pdo_dirty = True
        self._reset_objects(communication_only=cmd == C.NMT_RESET_COMMUNICATION)
        self._boot()

    def _on_nmt_state(self, new: int) -> None:
        log.info("drive %d: NMT %s -> %s", self.node_id, C.NMT_STATE_NAMES[self._nmt],
                 C.NMT_STATE_NAMES[new])
        if self._nmt == C.NMT_OPERATIONAL:
            self._leave_operational()
        self._nmt = new
        if new == C.NMT_OPERATIONAL:
            self._reload_pdo()
            self._syncs_since_rpdo = 0

    def _reset_objects(self, communication_only: bool) -> None:
        """NMT reset: the objects back to their EDS defaults (reset communication: 0x1000-0x1FFF)."""
        store = self.node.data_store
        for index in list(store):
            if not communication_only or 0x1000 <= index <= 0x1FFF:
                del store[index]
        self._unsubscribe_consumer()
        self._unsubscribe_rpdos()
        self._tpdo_last.clear()
        if not communication_only:
            self._cw = 0
            self._state = C.State.SWITCH_ON_DISABLED
        self._init_objects()

    def _leave_operational(self) -> None:
        # Communication lost to the drive's PDOs: a torque drive removes torque (CiA 402 0x6007
        # "disable voltage" reaction) rather than hold the last setpoint.
        if self._state in (C.State.OPERATION_ENABLED, C.State.QUICK_STOP_ACTIVE,
                           C.State.SWITCHED_ON, C.State.READY_TO_SWITCH_ON):
            self._set_state(C.State.SWITCH_ON_DISABLED)
        self._pending_rpdo = []

    def _on_sdo_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._nmt == C.NMT_STOPPED:
            self.counters["sdo_dropped"] += 1      # CiA 301: no SDO in STOPPED
            return
        self._sdo_request(can_id, data, timestamp)

    def _wall_heartbeat(self) -> None:
        """Heartbeat, consumer check and event-driven TPDOs on wall time (10 ms steps)."""
        last = -1e300
        while not self._wall_stop.is_set():
            period = self._heartbeat_period_s()
            now = time.monotonic()
            with self._lock:
                if period > 0 and now - last >= period - 1e-3:
                    last = now
                    self._send_heartbeat()
                self._check_consumer(now)
                if self._nmt == C.NMT_OPERATIONAL:
                    if self._pdo_dirty:
                        self._reload_pdo()
                    self._send_event_tpdos(now, changed_only=False)
            self._wall_stop.wait(0.01)

    def _configure_consumer(self, node: int, time_s: float) -> None:
        self._unsubscribe_consumer()
        self._consumer_last_s = None
        if node and time_s > 0:
            self._consumer_node, self._consumer_time_s = node, time_s
            self.network.subscribe(C.COB_HEARTBEAT + node, self._on_master_heartbeat)

    def _unsubscribe_consumer(self) -> None:
        if self._consumer_node is not None:
            try:
                self.network.unsubscribe(C.COB_HEARTBEAT + self._consumer_node, self._on_master_heartbeat)
            except (KeyError, ValueError):
                pass
            self._consumer_node = None

    def _now_s(self) -> float:
        return self._drive_t_s if self.heartbeat_clock == "sync" else time.monotonic()

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self._consumer_last_s = self._now_s()

    def _check_consumer(self, now_s: float) -> None:
        # CiA 301: monitoring starts with the first heartbeat received.
        if self._consumer_node is None or self._consumer_last_s is None:
            return
        if now_s - self._consumer_last_s > self._consumer_time_s + 1e-9:
            self._consumer_last_s = None
            log.warning("drive %d: master heartbeat lost", self.node_id)
            if self._state == C.State.OPERATION_ENABLED:
                self.enter_fault(C.EMCY_HEARTBEAT)
            else:
                self._send_emcy(C.EMCY_HEARTBEAT, C.ERR_REG_GENERIC | C.ERR_REG_COMMUNICATION, b"")

    # ----------------------------------------------------------------------------------------
    # PDOs
    # ----------------------------------------------------------------------------------------
    def _unsubscribe_rpdos(self) -> None:
        for cob, cb in self._rpdo_subs:
            try:
                self.network.unsubscribe(cob, cb)
            except (KeyError, ValueError):
                pass
        self._rpdo_subs = []

    def _rpdo_maps(self) -> list[Any]:
        return [m for m in self.node.rpdo.map.values() if m.enabled and m.map]

    def _reload_pdo(self) -> None:
        """Re-read every RPDO/TPDO's parameters from the object dictionary (after SDO configuration)."""
        if not self._pdo_dirty:
            return
        self._unsubscribe_rpdos()
        for key, rpdo in self.node.rpdo.map.items():
            rpdo.read(from_od=False)
            try:                                # read() subscribes a valid PDO; the drive does it itself
                self.network.unsubscribe(rpdo.cob_id, rpdo.on_message)
            except (KeyError, ValueError):
                pass
            if key not in self._rpdo_cb_added:
                rpdo.add_callback(self._on_rpdo)
                self._rpdo_cb_added.add(key)
            if rpdo.enabled:
                self.network.subscribe(rpdo.cob_id, rpdo.on_message)
                self._rpdo_subs.append((rpdo.cob_id, rpdo.on_message))
        for tpdo in self.node.tpdo.map.values():
            tpdo.read(from_od=False)
            if tpdo.enabled:
                # A LocalNode "receives" its own TPDO COB-ID otherwise; the drive only sends it.
                try:
                    self.network.unsubscribe(tpdo.cob_id, tpdo.on_message)
                except (KeyError, ValueError):
                    pass
        self._tpdo_last.clear()
        self._pdo_dirty = False
        log.info("drive %d: RPDOs %s, TPDOs %s", self.node_id,
                 [(hex(m.cob_id or 0), m.trans_type, m.length) for m in self.node.rpdo.map.values() if m.enabled],
                 [(hex(m.cob_id or 0), m.trans_type, m.length) for m in self.node.tpdo.map.values() if m.enabled])

    def _on_rpdo(self, pdo_map: Any) -> None:
        data = bytes(pdo_map.data)
        with self._lock:
            if self._nmt != C.NMT_OPERATIONAL:
                return
            n = (pdo_map.length + 7) // 8
            if len(data) < n:
                # CiA 301: a PDO shorter than its mapping is not processed.
                self.counters["malformed_rx"] += 1
                self._send_emcy(C.EMCY_PDO_LENGTH, C.ERR_REG_GENERIC | C.ERR_REG_COMMUNICATION, b"")
                return
            if len(data) > n:
                # Longer than mapped: the mapped bytes are applied, and EMCY 0x8220 says so.
                self.counters["rpdo_long"] += 1
                self._send_emcy(C.EMCY_PDO_LENGTH_EXCEEDED, C.ERR_REG_GENERIC | C.ERR_REG_COMMUNICATION, b"")
                data = data[:n]
            self.counters["rpdo_rx"] += 1
            self._rpdo_t_s = self._drive_t_s
            self._syncs_since_rpdo = 0
            if pdo_map.trans_type is not None and pdo_map.trans_type <= C.PDO_TRANS_SYNC_MAX:
                self._pending_rpdo.append((pdo_map, data))   # synchronous: acts at the next SYNC
            else:
                self._apply_rpdo(pdo_map, data)

    def _apply_rpdo(self, pdo_map: Any, data: bytes) -> None:
        pdo_map.data = bytearray(data)
        for var in pdo_map.map:
            # Copy into the object dictionary through set_data so the write hooks run
            # (controlword -> state machine), as an SDO write would.
            self.node.set_data(var.index, var.subindex, var.get_data())

    def _tpdo_frame(self, tpdo: Any) -> bytes:
        for var in tpdo.map:
            try:
                var.set_data(self.node.get_data(var.index, var.subindex))
            except SdoAbortedError:       # no value and no default in the EDS: its bits stay 0
                pass
        return bytes(tpdo.data)

    def _send_tpdo(self) -> None:
        """At SYNC: synchronous TPDOs (1..240 every n-th SYNC; 0 when the data changed)."""
        if self._tpdo_stopped:
            return
        for key, tpdo in self.node.tpdo.map.items():
            tt = tpdo.trans_type
            if not tpdo.enabled or tt is None or tt > C.PDO_TRANS_SYNC_MAX or not tpdo.map:
                continue
            if tt >= 1 and self._sync_count % tt:
                continue
            data = self._tpdo_frame(tpdo)
            if tt == 0 and self._tpdo_last.get(key, (None, 0.0))[0] == data:
                continue
            self._tpdo_last[key] = (data, self._now_s())
            self._send(tpdo.cob_id, data)
            self.counters["tpdo_tx"] += 1

    def _send_event_tpdos(self, now_s: float, changed_only: bool) -> None:
        """Event-driven TPDOs (types 254/255): on a change of their data (not within the inhibit
        time, sub 3, 100 us) and at every event timer expiry (sub 5, ms)."""
        if self._tpdo_stopped:
            return
        for key, tpdo in self.node.tpdo.map.items():
            tt = tpdo.trans_type
            if not tpdo.enabled or tt is None or tt < 254 or not tpdo.map:
                continue
            data = self._tpdo_frame(tpdo)
            last = self._tpdo_last.get(key)
            inhibit_s = (tpdo.inhibit_time or 0) * 1e-4
            timer_s = (tpdo.event_timer or 0) * 1e-3
            due = last is None or (last[0] != data and now_s - last[1] >= inhibit_s - 1e-9)
            if (not due and last is not None and not changed_only and timer_s > 0
                    and now_s - last[1] >= timer_s - 1e-9):
                due = True
            if due:
                self._tpdo_last[key] = (data, now_s)
                self._send(tpdo.cob_id, data)
                self.counters["tpdo_tx"] += 1

    def _rpdo_deadline_missed(self) -> bool:
        """CiA 301 RPDO deadline monitoring, armed by the first RPDO (see the class docstring)."""
        if self._rpdo_t_s is None or not self._rpdo_maps():
            return False
        timers = [t for t in (self._load(m.com_record.od.index, 5) for m in self._rpdo_maps()
                              if self._has(m.com_record.od.index, 5)) if t]
        if timers:
            return self._drive_t_s - self._rpdo_t_s > min(timers) * 1e-3 + 1e-9
        return self.rpdo_miss_limit > 0 and self._syncs_since_rpdo > self.rpdo_miss_limit

    # ----------------------------------------------------------------------------------------
    # SYNC: the drive period
    # ----------------------------------------------------------------------------------------
    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self._in_sync = True
            try:
                self._sync()
            finally:
                self._in_sync = False
            after, self._after_sync = self._after_sync, []
            for fn in after:
                fn()

    def _sync(self) -> None:
        """One SYNC (under the lock): the drive period that ended, then the coming one."""
        self.counters["sync_rx"] += 1
        period = self.period_s
        if self._sync_count > 0:
            # The period that just ended, with the torque latched at its start.
            self.wheel.advance(period, self._applied_nm)
            self._drive_t_s += period
            # a drive shows its speed limit taking the torque as an internal limit (statusword bit 11)
            self._speed_limited = self._applied_nm != 0.0 and self.wheel.motor_torque_nm == 0.0
        self._sync_count += 1
        while self._schedule and self._schedule[0][0] <= self._drive_t_s + 1e-9:
            _, fn, args = self._schedule.pop(0)
            fn(*args)
        operational = self._nmt == C.NMT_OPERATIONAL
        if operational and self._pdo_dirty:
            self._reload_pdo()
        if operational and self._pending_rpdo:
            pending, self._pending_rpdo = self._pending_rpdo, []
            for pdo_map, data_ in pending:
                self._apply_rpdo(pdo_map, data_)
        elif self._state == C.State.OPERATION_ENABLED and operational:
            self._syncs_since_rpdo += 1
            if self._rpdo_deadline_missed():
                self.counters["rpdo_missed"] += 1
                log.warning("drive %d: RPDO deadline missed (%d SYNCs)", self.node_id, self._syncs_since_rpdo)
                self._rpdo_t_s = None
                self.enter_fault(C.EMCY_RPDO_TIMEOUT)
        if self.heartbeat_clock == "sync":
            self._check_consumer(self._drive_t_s)
        if self._state == C.State.QUICK_STOP_ACTIVE and not 5 <= self._quick_stop_option() <= 8:
            # Options 1-4 for a torque drive: torque off (the ramp is this period), then
            # SWITCH ON DISABLED; options 5-8 stay in QUICK STOP ACTIVE, torque off.
            self._set_state(C.State.SWITCH_ON_DISABLED)
        self._latch_torque(period)
        self._publish()
        if self.heartbeat_clock == "sync":
            hb = self._heartbeat_period_s()
            if hb > 0 and self._drive_t_s - self._hb_last_t_s >= hb - 1e-9:
                self._hb_last_t_s = self._drive_t_s
                # Before the TPDO, so a master waiting for the TPDO has seen it.
                self._send_heartbeat()
        if operational:
            self._send_tpdo()
            if self.heartbeat_clock == "sync":
                self._send_event_tpdos(self._drive_t_s, changed_only=False)

    def _latch_torque(self, period_s: float) -> None:
        mode = self._load(C.MODES_OF_OPERATION_DISPLAY)
        target = self._load(C.TARGET_TORQUE)
        max_pm = self._load(C.MAX_TORQUE, default=C.INT16_MAX)
        if self._state != C.State.OPERATION_ENABLED or mode not in (C.MODE_PROFILE_TORQUE,
                                                                    C.MODE_CYCLIC_SYNC_TORQUE):
            self._demand_pm, self._applied_nm, self._limited = 0, 0.0, False
            return
        demand = max(-max_pm, min(max_pm, target))
        self._limited = demand != target
        if mode == C.MODE_PROFILE_TORQUE:
            slope = self._load(C.TORQUE_SLOPE)          # per mille per second, 0 = step
            if slope > 0:
                step = slope * period_s
                demand = int(round(max(self._demand_pm - step, min(self._demand_pm + step, demand))))
        self._demand_pm = demand
        self._applied_nm = C.permille_to_torque_nm(demand, self.rated_torque_nm)

    def _publish(self) -> None:
        rated = self.rated_torque_nm
        self._store(C.VELOCITY_ACTUAL, C.encode_velocity(self.wheel.rate_rad_s, self.velocity_unit,
                                                         self.velocity_scale))
        self._store(C.TORQUE_DEMAND, self._demand_pm)
        self._store(C.TORQUE_ACTUAL, C.torque_nm_to_permille(self.wheel.motor_torque_nm, rated)
                    if self._sync_count > 1 else 0)
        self._store(C.STATUSWORD, self._statusword())
