"""The OreSat reaction wheel, emulated: its CANopen node around the Dahl wheel model.

``SimOresatWheel`` is an ``sim.canopen_node.EmulatedNode`` (a canopen ``LocalNode`` on the wheel's
dictionary, which the caller gives: ``drivers.oresat_wheel.dictionary``, the maker's EDS as
``oresat-configs`` writes it or the same objects built in) speaking the wheel's dialect byte for byte
(docs/wheels.md, ``oresat``); its frame layouts are written here again, from the wheel's side, so
that the driver's decoding is checked against an encoding of its own:

* SDO server: 0x4000 ctrl_stat and 0x4001 motor read live; 0x4004:01 requested state (1 idle, 4
  torque control, 13 clear errors; any other value is refused with abort 0x06090030, where the
  firmware would run a calibration or a speed law this emulator does not have; a request other than
  13 while errors are latched is taken and dropped); 0x4005:01 setpoint (N-m in torque control),
  applied only when it differs from the last value written, and dropped (but remembered) outside
  torque control; a non-finite or |x| > 1e5 setpoint is refused (abort 0x06090030); 0x4007:01
  reboot (boot-up frame, idle, setpoint 0).
* TPDO1 (state, procedure result, errors; 6 bytes) and TPDO2 (velocity rev/s, motor current A; 8
  bytes), TPDO3, TPDO4 on their event timers: 100 ms in torque control, 5000 ms in idle, sent at once
  on a state change; heartbeat every 0x1017 ms (1000); an EMCY on every change of the error word
  (the word in bytes 4-7; code 0x0000 when cleared). TPDOs and heartbeat only in NMT operational
  (heartbeat in pre-operational too).
* Time base: ``advance_to(t_s)`` integrates the wheel to ``t_s`` with the torque applied, then sends
  what is due. ``heartbeat_clock="sync"``: the caller steps it (lockstep bench runs repeat exactly);
  ``"wall"``: a thread steps it every 10 ms on the monotonic clock (``rwdither emulate``).

Fault injection (now, or at a node time with ``schedule``): ``stop_heartbeat``, ``stop_tpdo``,
``silent`` (no TPDO, heartbeat or SDO answer), ``nack_setpoints(n)`` (abort 0x08000020), ``delay_sdo(s)``
(answers late), ``stick_speed`` (TPDO2 velocity frozen), ``set_errors(mask)`` (controller error: torque
off, EMCY), ``send_malformed(n, kind)`` (``tpdo1_dlc``, ``tpdo2_dlc``, ``heartbeat_dlc``, ``emcy_dlc``).
The wheel's error word has no overspeed bit: the wheel model's own speed limit takes the torque.
"""
from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError
from rwdither.drivers import cia402 as C
from rwdither.fsw.config import WheelParams
from rwdither.sim.canopen_node import EmulatedNode
from rwdither.sim.wheel import WheelModel

log = logging.getLogger(__name__)

ABORT_VALUE_RANGE = 0x06090030
ABORT_TRANSFER = 0x08000020


class W:
    """The wheel's side of its dialect: objects, states, frames, timers."""

    CTRL_STAT, MOTOR, REQUESTED, SIGNALS, REBOOT = 0x4000, 0x4001, 0x4004, 0x4005, 0x4007
    STATE_IDLE, STATE_CONTROLLER_ERROR, STATE_TORQUE_CONTROL, STATE_CLEAR_ERRORS = 1, 3, 4, 13
    COB_TPDO = (0x180, 0x280, 0x380, 0x480)
    TPDO1 = struct.Struct("<BBI")            # current_state, procedure_result, errors
    TPDO2 = struct.Struct("<ff")             # velocity rev/s, motor current A
    TPDO3 = struct.Struct("<ff")             # bus voltage V, bus current A
    TPDO4 = struct.Struct("<hhh")            # temperatures, 0.01 degC
    TPDO_PERIOD_CONTROL_S, TPDO_PERIOD_IDLE_S = 0.1, 5.0
    SETPOINT_MAX = 1e5
    TWO_PI = 2.0 * math.pi


class SimOresatWheel(EmulatedNode):
    """The emulated OreSat wheel (module docstring). ``od``: the wheel's ``ObjectDictionary``
    (``drivers.oresat_wheel.dictionary``).
    ``torque_constant_nm_per_a``: the motor current TPDO2 reports is the motor torque over it."""

    kind = "wheel"

    def __init__(self, network_or_bus: canopen.Network | can.BusABC, node_id: int, wheel_params: WheelParams,
                 od: canopen.ObjectDictionary, *, rate_rad_s: float = 0.0, wheel_dt_s: float = 1e-3,
                 heartbeat_clock: str = "sync", torque_constant_nm_per_a: float = 0.01) -> None:
        super().__init__(network_or_bus, node_id, canopen.LocalNode(int(node_id), od),
                         heartbeat_clock=heartbeat_clock,
                         counters=("sdo_rx", "setpoints", "setpoints_ignored", "state_requests", "frames_out",
                                   "sdo_dropped", "nacked"))
        self.params = wheel_params
        self.torque_constant_nm_per_a = float(torque_constant_nm_per_a)
        WheelModel(wheel_params, 0.0, wheel_dt_s).advance(wheel_dt_s, 0.0)     # compile the kernel now
        self.wheel = WheelModel(wheel_params, rate_rad_s, wheel_dt_s)
        self._wheel_dt_s = float(wheel_dt_s)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self._sdo_request = self.node.sdo.on_request
        self._t_s = 0.0
        self._schedule: list[tuple[float, Callable[..., Any], tuple]] = []
        self._silent = False
        self._nack = 0
        self._sdo_delay_s = 0.0
        self._stuck_rev_s: float | None = None
        self._t0_wall: float | None = None
        self._reset_wheel_state()

    def _reset_wheel_state(self) -> None:
        self.state = W.STATE_IDLE
        self.procedure_result = 0
        self.errors = 0
        self.applied_nm = 0.0
        self._last_setpoint = 0.0
        self._tpdo_last: dict[int, float] = {}
        self._hb_last_t_s = -math.inf
        self._burst = True

    # ------------------------------------------------------------------------ EmulatedNode
    def _load(self, index: int, sub: int = 0) -> Any:
        obj = self.node.object_dictionary[index]
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]
        return var.decode_raw(self.node.get_data(index, var.subindex))

    def _subscriptions(self) -> list:
        # the SDO server answers through _on_sdo_request (silence, delay, NMT stopped)
        return [(C.COB_NMT, self._on_nmt), (C.COB_SDO_RX + self.node_id, self._on_sdo_request)]

    def _on_join(self) -> None:
        self.network.unsubscribe(C.COB_SDO_RX + self.node_id, self._sdo_request)

    def _on_stop(self) -> None:
        self.network.subscribe(C.COB_SDO_RX + self.node_id, self._sdo_request)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:     # the wheel has no SYNC
        pass

    def _on_nmt_reset(self, cmd: int) -> None:
        if cmd == C.NMT_RESET_NODE:
            self._reset_wheel_state()
            self.node.data_store.clear()
        self._boot()
        self._burst = True

    def _on_nmt_state(self, new: int) -> None:
        self._nmt = new
        self._burst = True

    def _send(self, cob_id: int, data: bytes) -> None:
        self.counters["frames_out"] += 1
        super()._send(cob_id, data)

    def _wall_heartbeat(self) -> None:
        """The wheel on the monotonic clock: stepped every 10 ms."""
        self._t0_wall = time.monotonic() - self._t_s
        while not self._wall_stop.is_set():
            try:
                self.advance_to(time.monotonic() - self._t0_wall)
            except Exception:   # noqa: BLE001 - the emulator's thread survives anything
                log.exception("emulated OreSat wheel: step failed")
            self._wall_stop.wait(0.01)

    # ------------------------------------------------------------------------ read-out
    @property
    def t_s(self) -> float:
        """The wheel's own time (the last ``advance_to``)."""
        return self._t_s

    @property
    def velocity_rev_s(self) -> float:
        return self.wheel.rate_rad_s / W.TWO_PI

    @property
    def tpdo_period_s(self) -> float:
        """The TPDO event timer now: 100 ms in torque control, 5000 ms otherwise."""
        return W.TPDO_PERIOD_CONTROL_S if self.state == W.STATE_TORQUE_CONTROL else W.TPDO_PERIOD_IDLE_S

    # ------------------------------------------------------------------------ fault injection
    def schedule(self, at_t_s: float, action: Callable[..., Any] | str, *args: Any) -> None:
        """Run ``action(*args)`` at the first ``advance_to`` reaching ``at_t_s`` (a method name or a callable)."""
        fn = getattr(self, action) if isinstance(action, str) else action
        with self._lock:
            self._schedule.append((float(at_t_s), fn, args))
            self._schedule.sort(key=lambda e: e[0])

    def silent(self, on: bool = True) -> None:
        """No TPDO, heartbeat or SDO answer while ``on`` (a wheel unpowered or cut off the bus)."""
        self._silent = bool(on)

    def nack_setpoints(self, n: int = 1) -> None:
        """Refuse the next ``n`` setpoint writes (SDO abort 0x08000020)."""
        self._nack = int(n)

    def delay_sdo(self, delay_s: float) -> None:
        """Answer every SDO ``delay_s`` of wall time late (0: at once)."""
        self._sdo_delay_s = float(delay_s)

    def stick_speed(self, on: bool = True) -> None:
        """TPDO2 repeats the velocity of now (a frozen encoder reading) while ``on``."""
        self._stuck_rev_s = self.velocity_rev_s if on else None

    def set_errors(self, mask: int) -> None:
        """Latch ``mask`` in the error word: controller error (3), torque off, an EMCY, TPDO1 at once."""
        with self._lock:
            self._set_errors(int(mask) & 0xFFFFFFFF)

    def _malformed_frames(self) -> dict[str, tuple[int, bytes]]:
        nid = self.node_id
        return {"tpdo1_dlc": (W.COB_TPDO[0] + nid, b"\x04\x00\x00"), "tpdo2_dlc": (W.COB_TPDO[1] + nid, b"\x00" * 5),
                **super()._malformed_frames()}

    # ------------------------------------------------------------------------ the wheel's logic
    def _set_errors(self, mask: int) -> None:
        if mask == self.errors:
            return
        self.errors = mask
        if mask:
            self.state = W.STATE_CONTROLLER_ERROR
            self.applied_nm = 0.0
        self._burst = True
        data = struct.pack("<HB", 0x0000 if not mask else 0x1000, 0x01 if mask else 0x00) + b"\x00" + \
            struct.pack("<I", mask)
        self._send(C.COB_EMCY + self.node_id, data)
        self.counters["emcy_tx"] += 1

    def _request_state(self, state: int) -> None:
        self.counters["state_requests"] += 1
        if state not in (W.STATE_IDLE, W.STATE_TORQUE_CONTROL, W.STATE_CLEAR_ERRORS):
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if self.errors and state != W.STATE_CLEAR_ERRORS:
            log.info("emulated OreSat wheel: state %d dropped (errors latched)", state)
            return
        if state == W.STATE_CLEAR_ERRORS:
            self._set_errors(0)
            state = W.STATE_IDLE
            self.procedure_result = 1
        if state != self.state:
            self.state = state
            self._burst = True
            if state != W.STATE_TORQUE_CONTROL:
                self.applied_nm = 0.0

    def _setpoint(self, value: float) -> None:
        self.counters["setpoints"] += 1
        if not math.isfinite(value) or abs(value) > W.SETPOINT_MAX:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        if value == self._last_setpoint:
            self.counters["setpoints_ignored"] += 1        # acted on only when it changed
            return
        self._last_setpoint = value
        if self.state == W.STATE_TORQUE_CONTROL:
            lim = self.params.motor_torque_limit_nm
            self.applied_nm = max(-lim, min(lim, value))
        else:
            self.counters["setpoints_ignored"] += 1        # dropped, and remembered as the last value

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        with self._lock:
            if index == W.REQUESTED and subindex == 1:
                self._request_state(data[0])
            elif index == W.SIGNALS and subindex == 1:
                if self._nack > 0:
                    self._nack -= 1
                    self.counters["nacked"] += 1
                    raise SdoAbortedError(ABORT_TRANSFER)
                self._setpoint(struct.unpack("<f", bytes(data))[0])
            elif index == W.REBOOT and subindex == 1 and data[0]:
                self._reset_wheel_state()
                self._boot()

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        if index == W.CTRL_STAT:
            return {1: self.state, 2: self.procedure_result, 3: self.errors}.get(subindex)
        if index == W.MOTOR:
            return {1: self._tpdo_velocity(), 2: self._current_a()}.get(subindex)
        return None

    def _tpdo_velocity(self) -> float:
        return self._stuck_rev_s if self._stuck_rev_s is not None else self.velocity_rev_s

    def _current_a(self) -> float:
        if self.state != W.STATE_TORQUE_CONTROL or not self.torque_constant_nm_per_a:
            return 0.0
        return self.wheel.motor_torque_nm / self.torque_constant_nm_per_a

    def _on_sdo_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.counters["sdo_rx"] += 1
        if self._silent or self._nmt == C.NMT_STOPPED:
            self.counters["sdo_dropped"] += 1
            return
        if self._sdo_delay_s > 0:
            time.sleep(self._sdo_delay_s)
        self._sdo_request(can_id, data, timestamp)

    # ------------------------------------------------------------------------ time
    def advance_to(self, t_s: float) -> None:
        """Integrate the wheel to ``t_s`` (its own time) with the torque applied, run what is scheduled,
        then send the TPDOs and the heartbeat that are due."""
        with self._lock:
            dt = float(t_s) - self._t_s
            if dt > 0:
                self.wheel.advance(dt, self.applied_nm)
                self._t_s = float(t_s)
            while self._schedule and self._schedule[0][0] <= self._t_s + 1e-9:
                _, fn, args = self._schedule.pop(0)
                fn(*args)
            self._send_due(self._t_s)

    def _send_due(self, t: float) -> None:
        if self._silent:
            return
        hb = self._heartbeat_period_s()
        if hb > 0 and t - self._hb_last_t_s >= hb - 1e-9:
            self._hb_last_t_s = t
            self._send_heartbeat()
        if self._nmt != C.NMT_OPERATIONAL or self._tpdo_stopped:
            return
        period = self.tpdo_period_s
        burst, self._burst = self._burst, False
        nid = self.node_id
        frames = (W.TPDO1.pack(self.state, self.procedure_result, self.errors),
                  W.TPDO2.pack(self._tpdo_velocity(), self._current_a()),
                  W.TPDO3.pack(0.0, 0.0), W.TPDO4.pack(2500, 2500, 2500))
        for k, data in enumerate(frames):
            last = self._tpdo_last.get(k)
            if burst or last is None or t - last >= period - 1e-9:
                self._tpdo_last[k] = t
                self._send(W.COB_TPDO[k] + nid, data)
                self.counters["tpdo_tx"] += 1
