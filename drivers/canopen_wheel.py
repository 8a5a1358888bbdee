"""CiA 402 reaction wheel drive over CANopen (canopen + python-can): a ``WheelBackend``.

``CanopenWheel`` boots a CiA 402 torque drive, then runs the drive cycle at ``cycle_hz``
(50-100 Hz typical), holding the latest 2-5 Hz ``WheelCommand``:

    cycle k at mission time t_k:  supervise -> [heartbeat if due] -> RPDO1 (controlword,
    target torque = clamp(setpoint + electronics dither(t_k))) -> SYNC -> (lockstep: wait for
    the TPDO1 answering this SYNC, at most tpdo_timeout_s)

Timing contract (stated once, tested): the target torque sent in cycle k is applied by the
drive at SYNC k and held over [t_k, t_k+1); the TPDO1 answering SYNC k carries the velocity at
t_k, i.e. after the torques of cycles 0..k-1, and the torque the motor produced over
[t_k-1, t_k). A ``TachSample`` is stamped with t_k.

Supervision (each a latched fault; the first one is kept in ``fault``): the receive side's
(``drivers.can_decoder.DriveReceiver``: ``heartbeat_lost``, ``tpdo_timeout``, ``emcy:0xXXXX``,
``drive_fault``, ``drive_disabled``, ``drive_reset`` / ``drive_not_operational``,
``malformed_frames``, ``unexpected_frames``), ``drive_disabled_unseen`` (the drive left OPERATION
ENABLED between two SYNCs and the cyclic controlword put it back before its TPDO: zero torque
actual under a demand) and ``bus_error`` (10 sends failed in a row). On a
fault the driver sends zero torque for one cycle with the drive enabled, then the SHUTDOWN
controlword with zero torque for as long as it cycles.

Requirements: DRV-001 torque clamped to torque_limit_nm and re-clamped in the per-mille domain
before encoding; DRV-002 ``enable=False`` or a non-finite setpoint gives zero torque;
DRV-003 supervision faults end with zero torque on the wire; DRV-004 malformed or unexpected
frames are counted and never raise; DRV-005 ``stop()`` is orderly and idempotent.

A raw CAN log of a session is decoded, without transmitting, by
``drivers.can_decoder.ListenOnlyCanWheel``, with the same receive code and frame layouts.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError, PeriodicDevice
from rwdither.drivers.can_decoder import DriveReceiver, open_can_bus
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, build_table, choice, integer, num, text
from rwdither.fsw.interfaces import TachFormat, WheelCommand

log = logging.getLogger(__name__)

LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc")


@dataclass(frozen=True)
class CanBusParams:
    """The CAN wheel bus and the CiA 402 drive on it (config section ``can``)."""

    interface: str = text(doc="python-can interface: virtual, socketcan, slcan, pcan, ...")
    profile: str = text(doc="the wheel product on the bus (harness.wheels, docs/wheels.md): cia402, oresat")
    channel: str = text(doc="python-can channel: vcan0, /dev/ttyACM0, PCAN_USBBUS1, ...")
    bitrate: int = integer(ge=10_000, le=1_000_000, doc="CAN bit rate, bit/s")
    node_id: int = integer(ge=1, le=127, doc="drive node id")
    master_node_id: int = integer(ge=1, le=127, doc="our node id (heartbeat producer)")
    cycle_hz: float = num(ge=20, le=200, doc="SYNC / PDO cycle frequency")
    mode: str = choice("cst", "tq", doc="cst: cyclic synchronous torque (10); tq: profile torque (4)")
    eds: str = text(doc="the drive's EDS (a bench config: relative to the config file); '' = the project's")
    rated_torque_nm: float = num(ge=0, doc="motor rated torque (per-mille base): checked against 0x6076 "
                                           "where the drive has it, used where it has not; 0 = the drive's")
    torque_constant_nm_per_a: float = num(ge=0, doc="motor torque constant: rated torque = 0x6075 rated "
                                                    "current x this, for a drive without 0x6076; 0 = none")
    torque_slope_permille_s: int = integer(ge=0, le=0x7FFFFFFF, doc="tq: torque slope 0x6087 written at "
                                                                     "boot; 0 = the largest the object holds")
    emcy_informational: str = text(doc="EMCY codes counted and logged, not fatal: comma separated, four hex "
                                       "digits, x any digit (0x81xx)")
    torque_limit_nm: float = num(gt=0, doc="driver torque clamp (also written to 0x6072)")
    velocity_unit: str = choice("rpm", "rad_s", "counts", doc="unit of velocity actual 0x606C")
    velocity_scale: float = num(gt=0, doc="0x606C increments per velocity_unit (counts: per revolution)")
    heartbeat_period_s: float = num(ge=0.01, le=10, doc="our and the drive's heartbeat period")
    heartbeat_timeout_s: float = num(gt=0, le=60, doc="heartbeat consumer time, both directions")
    tpdo_timeout_s: float = num(gt=0, le=10, doc="no TPDO1 for this long -> fault tpdo_timeout")
    can_log_path: str = text(doc="raw CAN log (.blf, .asc, .log, .csv, .trc); empty = off")

    def validate(self, path: str) -> None:
        if not self.interface:
            raise ConfigError(f"{path}.interface: must not be empty")
        if self.master_node_id == self.node_id:
            raise ConfigError(f"{path}.master_node_id: must differ from node_id ({self.node_id})")
        if self.heartbeat_timeout_s <= self.heartbeat_period_s:
            raise ConfigError(f"{path}.heartbeat_timeout_s: must be > heartbeat_period_s "
                              f"({self.heartbeat_period_s:g}), got {self.heartbeat_timeout_s:g}")
        if self.tpdo_timeout_s < 2.0 / self.cycle_hz:
            raise ConfigError(f"{path}.tpdo_timeout_s: must be >= two cycles ({2.0 / self.cycle_hz:g} s), "
                              f"got {self.tpdo_timeout_s:g}")
        if self.rated_torque_nm and self.torque_limit_nm > self.rated_torque_nm * C.INT16_MAX / 1000.0:
            raise ConfigError(f"{path}.torque_limit_nm: beyond the per-mille range of the rated torque")
        try:
            C.parse_emcy_patterns(self.emcy_informational)
        except ValueError as e:
            raise ConfigError(f"{path}.emcy_informational: {e}") from None
        if self.can_log_path and Path(self.can_log_path).suffix.lower() not in LOG_SUFFIXES:
            raise ConfigError(f"{path}.can_log_path: must end in one of {', '.join(LOG_SUFFIXES)}, "
                              f"got {self.can_log_path!r}")


#: A complete ``can`` section for the emulated drive (``rwdither emulate``) on a virtual bus.
DEFAULT_CAN: dict[str, Any] = {
    "interface": "virtual",
    "profile": "cia402",
    "channel": "rwdither",
    "bitrate": 500_000,
    "node_id": 5,
    "master_node_id": 1,
    "cycle_hz": 100.0,
    "mode": "cst",
    "eds": "",
    "rated_torque_nm": 0.5,
    "torque_constant_nm_per_a": 0.0,
    "torque_slope_permille_s": 0,
    "emcy_informational": C.DEFAULT_EMCY_INFORMATIONAL,
    "torque_limit_nm": 0.5,
    "velocity_unit": "rpm",
    "velocity_scale": 100.0,
    "heartbeat_period_s": 0.1,
    "heartbeat_timeout_s": 0.35,
    "tpdo_timeout_s": 0.05,
    "can_log_path": "",
}


def can_params(overrides: Mapping[str, Any] | None = None, path: str = "can") -> CanBusParams:
    """``DEFAULT_CAN`` with ``overrides`` merged on top, validated."""
    return build_table(CanBusParams, {**DEFAULT_CAN, **dict(overrides or {})}, path)


class _ClockStamp:
    """Log timestamps on a lockstep session's own timeline.

    The cycle marks each drive cycle's start: (wall time, mission time). A frame's wall timestamp
    (the bus's, or the send time for our own frames) maps to the mission time of the cycle it went
    onto the bus in, plus 1 us for each frame already stamped in that cycle, so frames keep their
    bus order (ASC and candump files store microseconds) and a frame logged late by the receive
    thread still lands in its own cycle. Before the first cycle (boot), frames get the clock's time.
    """

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._marks: deque[tuple[float, float]] = deque(maxlen=256)
        self._n: dict[float, int] = {}

    def mark(self, t_s: float) -> None:
        self._marks.append((time.time(), t_s))

    def __call__(self, wall_s: float) -> float:          # called under the logger's lock
        t = None
        # a snapshot (copied in one step under the GIL): the cycle appends marks from its own thread
        for wall, tm in reversed(tuple(self._marks)):
            if wall <= wall_s:
                t = tm
                break
        if t is None:
            t = self._clock.now_s()
        n = self._n.get(t, -1) + 1
        self._n[t] = n
        if len(self._n) > 512:
            for old in sorted(self._n)[:256]:
                del self._n[old]
        return t + 1e-6 * n


class _LockedLogger(can.Listener):
    """A python-can ``Logger`` (format from the file suffix) shared by the rx and tx paths.

    ``stamp``: where a frame's logged time comes from; None keeps the bus's own timestamps (a
    real bus: the adapter's clock). A lockstep session on a simulated clock runs faster than real
    time, so there the driver stamps frames with the mission clock: the log then has the
    session's own timeline and replays at its drive cycle.
    """

    def __init__(self, path: str, stamp: Any = None) -> None:
        self._writer = can.Logger(path)
        self._lock = threading.Lock()
        self._closed = False
        self._stamp = stamp
        self.errors = 0

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._write(msg)

    def send_and_log(self, bus: can.BusABC, msg: can.Message) -> None:
        """Send our own frame and log it. In lockstep (``stamp`` set) both happen under one lock,
        so a reply the receive thread logs cannot get ahead of the frame it answers; on a real bus
        the send stays outside the lock (a blocking send must never hold up the receive thread)."""
        if self._stamp is None:
            bus.send(msg)
            msg.timestamp = time.time()
            self.on_message_received(msg)
            return
        with self._lock:
            bus.send(msg)
            msg.timestamp = time.time()
            self._write(msg)

    def _write(self, msg: can.Message) -> None:
        if self._closed:
            return
        # One bus per log: the channel is left to the writer's default, since python-can turns a
        # channel name's trailing digits into the BLF channel number (which then may not fit).
        rec = copy.copy(msg)
        rec.channel = None
        if self._stamp is not None:
            rec.timestamp = self._stamp(msg.timestamp)
        try:
            self._writer.on_message_received(rec)
        except Exception as e:       # a log must never stop the bus
            self.errors += 1
            if self.errors == 1:
                log.error("raw CAN log write failed: %s", e)

    def stop(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._writer.stop()


class _MasterNetwork(canopen.Network):
    """canopen ``Network`` whose transmissions also reach the raw CAN log."""

    tx_listener: _LockedLogger | None = None

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if not self.bus:
            raise RuntimeError("Not connected to CAN bus")
        msg = can.Message(is_extended_id=can_id > 0x7FF, arbitration_id=can_id, data=data,
                          is_remote_frame=remote, is_rx=False)
        with self.send_lock:
            if self.tx_listener is not None:
                self.tx_listener.send_and_log(self.bus, msg)
            else:
                self.bus.send(msg)
        self.check()


class _FrameListener(can.Listener):
    def __init__(self, owner: CanopenWheel) -> None:
        self._owner = owner

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self._owner._on_frame(msg)
        except Exception:      # a receive thread must survive any frame
            self._owner.counters["malformed"] += 1
            log.exception("frame handling failed")

    def on_error(self, exc: Exception) -> None:
        """The bus failed under python-can's notifier (the adapter unplugged, the port gone): a
        latched ``bus_error``, one warning, and the notifier ends quietly (no thread traceback)."""
        self._owner._on_bus_error(exc)

    def stop(self) -> None:
        pass


_MISSED_BEFORE_NO_WAIT = 3
_MISSED_WAIT_S = 0.25            # lockstep wait bound after an unanswered cycle


def close_master_bus(dev: Any) -> None:
    """Release a CANopen master's bus (CanopenWheel, drivers.oresat_wheel.OresatWheel): the notifier
    stopped, the node's handlers back and the node removed from the network, the raw CAN log
    closed, the bus shut down unless it was the caller's."""
    net, dev._network = dev._network, None
    if net is not None:
        if net.notifier is not None:
            net.notifier.stop(canopen.Network.NOTIFIER_SHUTDOWN_TIMEOUT)   # stops the log too
        # RemoteNode.remove_network unsubscribes the handlers _open() took off.
        nid = dev.params.node_id
        net.subscribe(C.COB_HEARTBEAT + nid, dev.node.nmt.on_heartbeat)
        net.subscribe(C.COB_EMCY + nid, dev.node.emcy.on_emcy)
        try:
            del net[nid]
        except (KeyError, ValueError):
            pass
    if dev._can_log is not None:
        dev._can_log.stop()
        dev._can_log = None
    if dev._bus is not None and dev._bus is not dev._bus_in:
        try:
            dev._bus.shutdown()
        except Exception as e:       # closing a dead adapter
            log.debug("bus shutdown: %s", e)
    dev._bus = None


class CanopenWheel(DriveReceiver, PeriodicDevice):
    """A CiA 402 torque drive as a ``drivers.base.WheelBackend``, on ``drivers.base.PeriodicDevice``:
    ``_open`` boots the drive, ``_cycle`` is one SYNC cycle, ``_close`` zeroes torque and disables;
    the base owns the cycle thread (absolute deadlines, ``overruns``) and start/stop.

    ``params``: validated ``CanBusParams``. ``tach_format``: the tachometer word the velocity
    is re-quantized to. ``clock``: mission time (``MonotonicClock`` when ``threaded``; with
    ``threaded=False`` the caller runs ``cycle_once(t_s)`` with its own time). ``bus``: a
    python-can bus to use instead of opening one from ``params`` (it is not shut down by
    ``stop()``). ``malformed_limit`` / ``unexpected_limit``: frames per second of mission time
    that make a fault. ``boot_timeout_s``: wall-time bound of the CiA 402 enable sequence.
    ``eds_path`` (else ``params.eds``, else the project's EDS): the drive's dictionary, read by
    ``drivers.cia402.load_eds`` here, before any bus opens (``EdsError``, exit 2, for a file that
    cannot be read or lacks what the driver uses).
    ``lockstep_wait_s``: wall-time bound of the wait for the TPDO in ``cycle_once`` while the
    drive has been answering (default ``max(tpdo_timeout_s, 2.0)``): it only keeps lockstep runs
    deterministic on a host that stalls threads (a loaded 2-core machine stalls them for hundreds
    of ms); supervision runs on mission time regardless. After an unanswered cycle the bound is
    ``_MISSED_WAIT_S``, and after three in a row there is no wait, so a silent drive costs about
    2.5 s of wall time, not seconds per cycle.
    Reception, supervision and ``read_tach`` / ``read_drive_torque`` are ``DriveReceiver``'s.
    """

    params: CanBusParams            # set by DriveReceiver (declared here for the type checker)
    _t_now_s: float | None
    _fault_action = " (zero torque, then disable)"
    device_name = "canopen-wheel"

    def __init__(self, params: CanBusParams, tach_format: TachFormat, clock: Clock, threaded: bool = True,
                 bus: can.BusABC | None = None, *, eds_path: str | None = None, malformed_limit: int = 5,
                 unexpected_limit: int = 50, boot_timeout_s: float = 2.0,
                 lockstep_wait_s: float | None = None, lockstep: bool | None = None) -> None:
        # lockstep (a simulated clock; the default without a thread): each cycle waits for the TPDO
        # answering its SYNC as long as ``lockstep_wait_s`` and the raw CAN log is stamped in mission
        # time; unthreaded in real time (the bench's one tick thread): the wait is at most half a
        # period and the log keeps the bus's own timestamps
        self.lockstep = (not threaded) if lockstep is None else bool(lockstep)
        self._bus_in = bus
        self._eds = eds_path or params.eds or C.default_eds_path()
        # The drive's dictionary, read and checked before any bus is opened (EdsError: bad input).
        self._od = C.load_eds(self._eds, params.node_id)
        #: EMCYs received while booting: (code, name), in order.
        self.boot_emcy: list[tuple[int, str]] = []
        #: PDO communication parameters the boot disabled (vendor defaults the driver does not use).
        self.disabled_pdos: list[int] = []
        self._boot_timeout_s = boot_timeout_s
        self._lockstep_wait_s = (max(params.tpdo_timeout_s, 2.0) if lockstep_wait_s is None
                                 else float(lockstep_wait_s))
        counters = ("tpdo_rx", "tpdo_timeouts", "emcy", "malformed", "unexpected", "heartbeat_lost",
                    "sdo_errors", "cycles", "clamped", "rpdo_tx", "sync_tx", "heartbeat_tx", "heartbeat_rx",
                    "overruns", "send_errors", "error_frames", "rejected", "commands", "cycle_errors",
                    "reenabled_unseen", "emcy_info", "not_following")
        super().__init__(params, tach_format, clock, malformed_limit=malformed_limit,
                         unexpected_limit=unexpected_limit, counter_names=counters)
        PeriodicDevice.__init__(self, clock, 1.0 / params.cycle_hz, threaded=threaded)
        self._network: _MasterNetwork | None = None
        self._bus: can.BusABC | None = None
        self._can_log: _LockedLogger | None = None
        self._stamp: _ClockStamp | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        self._reset_receiver()
        self._started = False
        self._fault_cycles = 0
        self._cmd: WheelCommand | None = None
        self._missed_in_row = 0
        self._early: tuple[float, WheelCommand, int, int] | None = None   # (for SYNC at, cmd, cw, pm)
        self._hb_tx_t_s = -math.inf
        self._send_fail_row = 0
        self.max_permille = 0
        self._boot_emcy_pending: int | None = None
        self._follow_missed = 0
        self._rx_statusword = 0

    # ----------------------------------------------------------------------------------------
    # WheelBackend (read_tach, read_drive_torque, fault: DriveReceiver)
    # ----------------------------------------------------------------------------------------
    def _open(self) -> None:
        """``start()``: boot the drive to OPERATION ENABLED (the base then starts the cycle thread if
        ``threaded``).

        NMT pre-operational -> SDO: device type, supported drive modes 0x6502, the mapped objects,
        torque scale (0x6076 / can.rated_torque_nm / 0x6075 x can.torque_constant_nm_per_a),
        velocity unit (0x60A9 or the config), max torque 0x6072, mode 0x6060 (read back 0x6061),
        tq: torque slope 0x6087 / cst: interpolation period 0x60C2, cycle period 0x1006, every
        other PDO disabled, RPDO1/TPDO1 mapped and read back, heartbeat producer 0x1017 and
        consumer 0x1016 -> NMT start -> CiA 402 enable sequence over SDO (fault reset if
        needed). docs/bench_can.md "Bring up your drive" lists the order and every refusal. An
        EMCY of a fatal class that arrived during boot and was not reset is reported by raising.
        Raises DriverError (cause kept) and releases the bus on failure.
        """
        self._reset_state()
        def boot() -> None:
            self._open_bus()
            self._boot()
            self._check_boot_emcy()
        self._guarded(boot, "CAN wheel boot failed")
        self._started = True
        self._cycling = True

    def _close(self) -> None:
        """``stop()`` (after the cycle thread ended): zero torque, disable (disable operation,
        shutdown), NMT pre-operational, close the log and the bus."""
        self._started = False
        self._cycling = False
        p = self.params
        try:
            # Zero torque with the power stage still on for one period, then disable operation:
            # the drive never sees a torque step from the power stage switching off under load.
            for cw in (C.CW_ENABLE_OPERATION, C.CW_DISABLE_OPERATION):
                self._tx(C.COB_RPDO1 + p.node_id, C.encode_rpdo1(cw, 0))
                self._tx(C.COB_SYNC, b"")
            # Our heartbeat ends with the cycle: the drive's consumer is disarmed first, or the
            # drive raises EMCY 0x8130 (heartbeat lost) a consumer time after every run.
            self._sdo_write(C.HEARTBEAT_CONSUMER, struct.pack("<I", 0), sub=1, required=False)
            self._sdo_write(C.CONTROLWORD, struct.pack("<H", C.CW_SHUTDOWN), required=False)
            self._tx(C.COB_NMT, C.encode_nmt(C.NMT_ENTER_PRE_OPERATIONAL, p.node_id))
        except Exception as e:                                 # stop() must not raise
            log.warning("CAN wheel stop: %s", e)
        self._close_bus()

    @property
    def network(self) -> canopen.Network | None:
        """The canopen ``Network`` on the wheel's bus while started (None before and after): other
        nodes' drivers on the same bus subscribe to their own COB-IDs there."""
        return self._network

    def write_command(self, cmd: WheelCommand) -> None:
        """Hold ``cmd`` from the next SYNC on. Unthreaded, between a cycle's TPDO and the next SYNC
        (the bench's flight cycle), its RPDO goes out at once, on the tick whose tach it answers
        (REQ BEN-019): a synchronous RPDO acts at the next SYNC either way, so the wheel sees the
        same torque at the same SYNC, sent as soon as it is known, not at the start of the next tick."""
        rpdo: tuple[int, int] | None = None
        with self._lock:
            self._cmd = cmd
            self.counters["commands"] += 1
            if not self.threaded and self._cycling and self._t_now_s is not None and self._fault is None:
                t_next = self._sync_t_s + 1.0 / self.params.cycle_hz
                if self._early is None or abs(self._early[0] - t_next) > 1e-9:
                    rpdo = self._output(t_next)
                    self._early = (t_next, cmd, *rpdo)
        if rpdo is not None and self._tx(C.COB_RPDO1 + self.params.node_id, C.encode_rpdo1(*rpdo)):
            self.counters["rpdo_tx"] += 1

    def cycle_once(self, t_s: float) -> None:
        """Lockstep: one drive cycle at mission time ``t_s``; returns once the TPDO answering
        this cycle's SYNC arrived (at most ``lockstep_wait_s`` of wall time; no wait after three
        unanswered cycles in a row, until the drive answers again). The base's cycle (also the own
        thread's), after refusing a wheel that is not started (``DriverError``)."""
        if not self._cycling:
            raise DriverError("CAN wheel not started")
        super().cycle_once(float(t_s))

    # ----------------------------------------------------------------------------------------
    # boot
    # ----------------------------------------------------------------------------------------
    def _guarded(self, fn: Callable[[], Any], what: str) -> None:
        """Run a start-up step; on any failure close the bus and raise ``DriverError``."""
        try:
            fn()
        except Exception as e:
            self._close_bus()
            if isinstance(e, DriverError):
                raise
            raise DriverError(f"{what}: {e}") from e

    def _open_bus(self) -> None:
        p = self.params
        self._bus = self._bus_in if self._bus_in is not None else open_can_bus(p)
        net = _MasterNetwork(self._bus)
        net.listeners.append(_FrameListener(self))  # type: ignore[arg-type]  # a can.Listener is called the same
        if p.can_log_path:
            self._stamp = _ClockStamp(self.clock) if self.lockstep else None
            self._can_log = _LockedLogger(p.can_log_path, self._stamp)
            net.listeners.append(self._can_log)  # type: ignore[arg-type]
            net.tx_listener = self._can_log
        self.node = canopen.RemoteNode(p.node_id, self._od)
        net.add_node(self.node)
        # Heartbeat and EMCY are parsed here with length checks (canopen's handlers would raise
        # on a short frame); the valid ones are passed on to canopen's consumers.
        net.unsubscribe(C.COB_HEARTBEAT + p.node_id, self.node.nmt.on_heartbeat)
        net.unsubscribe(C.COB_EMCY + p.node_id, self.node.emcy.on_emcy)
        self._network = net
        net.connect()

    def _sdo_read(self, index: int, sub: int = 0) -> int:
        try:
            var = self.node.object_dictionary[index]
            if isinstance(var, canopen.objectdictionary.ODVariable):
                return self.node.sdo[index].raw
            return self.node.sdo[index][sub].raw
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as e:
            self.counters["sdo_errors"] += 1
            raise DriverError(f"SDO read 0x{index:04X}:{sub:02X} failed: {e}") from e

    def _sdo_write(self, index: int, data: bytes, sub: int = 0, required: bool = True) -> bool:
        try:
            self.node.sdo.download(index, sub, data)
            return True
        except (SdoAbortedError, SdoCommunicationError, can.CanError, RuntimeError) as e:
            self.counters["sdo_errors"] += 1
            if required:
                raise DriverError(f"SDO write 0x{index:04X}:{sub:02X} failed: {e}") from e
            log.warning("SDO write 0x%04X:%02X failed: %s", index, sub, e)
            return False

    def _has(self, index: int, sub: int | None = None) -> bool:
        """The drive's dictionary (its EDS) has ``index`` (and ``sub``)."""
        od = self.node.object_dictionary
        if index not in od:
            return False
        obj = od[index]
        return sub is None or isinstance(obj, canopen.objectdictionary.ODVariable) or sub in obj

    def _boot(self) -> None:
        p = self.params
        nid = p.node_id
        self._tx(C.COB_NMT, C.encode_nmt(C.NMT_ENTER_PRE_OPERATIONAL, nid), must=True)
        dev = self._sdo_read(C.DEVICE_TYPE)
        if dev & 0xFFFF != C.DEVICE_PROFILE_CIA402:
            # Some vendors put their own code here; 0x6502 below decides whether it is a torque drive.
            log.warning("node %d device type 0x%08X does not name CiA 402 (profile %d); going by 0x6502",
                        nid, dev, dev & 0xFFFF)
        mode = C.MODES[p.mode]
        self._check_modes(mode)
        self._check_mapped_objects()
        rated = self._torque_scale()
        self.rated_torque_nm = rated
        self._velocity_units()
        self.max_permille = C.max_permille_within(p.torque_limit_nm, rated)
        if self.max_permille < 1:
            raise DriverError(f"torque limit {p.torque_limit_nm:g} N-m is below one per mille of {rated:g}")
        # The drive's own limit is a second line behind the driver clamp; not every drive has it.
        if self._has(C.MAX_TORQUE):
            self._sdo_write(C.MAX_TORQUE, self._encode(C.MAX_TORQUE, min(0x7FFF, self.max_permille)),
                            required=False)
        self._sdo_write(C.MODES_OF_OPERATION, struct.pack("<b", mode))
        shown = self._sdo_read(C.MODES_OF_OPERATION_DISPLAY)
        if shown != mode:
            raise DriverError(f"drive shows mode {shown}, asked for {mode} ({p.mode})")
        self._mode_setup(mode)
        if self._has(C.CYCLE_PERIOD):
            self._sdo_write(C.CYCLE_PERIOD, struct.pack("<I", int(round(1e6 / p.cycle_hz))), required=False)
        self._stop_drive_sync()
        self._configure_pdos()
        self._sdo_write(C.HEARTBEAT_PRODUCER, struct.pack("<H", int(round(p.heartbeat_period_s * 1000))))
        consumer = C.heartbeat_consumer_entry(p.master_node_id, p.heartbeat_timeout_s)
        self._sdo_write(C.HEARTBEAT_CONSUMER, struct.pack("<I", consumer), sub=1, required=False)
        self._sdo_write(C.TARGET_TORQUE, struct.pack("<h", 0))
        self._tx(C.COB_NMT, C.encode_nmt(C.NMT_START, nid), must=True)
        self._enable()
        log.info("CAN wheel: node %d OPERATION ENABLED, mode %s, rated %.3f N-m, limit %d per mille",
                 nid, p.mode, rated, self.max_permille)

    def _encode(self, index: int, value: int, sub: int = 0) -> bytes:
        """``value`` in the data type the drive's dictionary gives ``index``, saturated to that type
        and to the LowLimit/HighLimit the dictionary gives the object."""
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
        lo, hi = {0x02: (-128, 127), 0x03: (-32768, 32767), 0x04: (C.INT32_MIN, C.INT32_MAX),
                  0x05: (0, 0xFF), 0x06: (0, 0xFFFF), 0x07: (0, 0xFFFFFFFF)}.get(obj.data_type or 0, (C.INT32_MIN,
                                                                                              C.INT32_MAX))
        if obj.min is not None:
            lo = max(lo, int(obj.min))
        if obj.max is not None:
            hi = min(hi, int(obj.max))
        return obj.encode_raw(max(lo, min(hi, int(value))))

    def _stop_drive_sync(self) -> None:
        """We produce the SYNC: a drive that generates it too (0x1005 bit 30, a vendor default on some
        traction controllers) is told to stop, and refused if it keeps on."""
        if not self._has(C.COB_ID_SYNC):
            return
        cob = self._sdo_read(C.COB_ID_SYNC)
        if not cob & C.SYNC_PRODUCER_BIT:
            return
        log.info("node %d generates SYNC (0x1005 = 0x%08X): clearing bit 30", self.params.node_id, cob)
        self._sdo_write(C.COB_ID_SYNC, struct.pack("<I", cob & ~C.SYNC_PRODUCER_BIT))
        cob = self._sdo_read(C.COB_ID_SYNC)
        if cob & C.SYNC_PRODUCER_BIT:
            raise DriverError(f"drive still generates SYNC (0x1005 = 0x{cob:08X}): two SYNC producers on the bus")

    def _check_modes(self, mode: int) -> None:
        """0x6502: the drive offers a torque mode, and the configured one."""
        if not self._has(C.SUPPORTED_DRIVE_MODES):
            raise DriverError("drive has no torque mode: its dictionary lacks 0x6502 (supported drive modes)")
        modes = self._sdo_read(C.SUPPORTED_DRIVE_MODES)
        if not modes & C.SUPPORTED_MODES_BITS:
            raise DriverError(f"drive has no torque mode: 0x6502 supported drive modes = 0x{modes:08X} has "
                              f"neither profile torque (bit 3) nor cyclic synchronous torque (bit 9)")
        if not modes >> C.MODE_SUPPORT_BIT[mode] & 1:
            other = next(k for k, v in C.MODES.items() if v != mode)
            raise DriverError(f"drive does not offer can.mode {self.params.mode} ({C.MODE_NAMES[mode]}): 0x6502 = "
                              f"0x{modes:08X}; it offers {other}: set can.mode: {other}")

    def _check_mapped_objects(self) -> None:
        needed = [C.MODES_OF_OPERATION, C.MODES_OF_OPERATION_DISPLAY, C.STATUSWORD, C.CONTROLWORD,
                  *(i for i, _s, _b in C.RPDO1_MAPPING + C.TPDO1_MAPPING)]
        for index in dict.fromkeys(needed):
            if not self._has(index):
                what = C.MAPPED_OBJECT_NAMES.get(index, "mode of operation")
                raise DriverError(f"the drive's dictionary lacks 0x{index:04X} ({what}), which the driver "
                                  f"needs{' in a PDO' if index in C.MAPPED_OBJECT_NAMES else ''}: not a "
                                  f"torque drive, or the wrong EDS (can.eds)")
        for pdo in (C.RPDO1_COMM, C.RPDO1_MAP, C.TPDO1_COMM, C.TPDO1_MAP):
            if not self._has(pdo):
                raise DriverError(f"the drive's dictionary lacks 0x{pdo:04X}: RPDO1/TPDO1 cannot be configured")

    def _torque_scale(self) -> float:
        """Rated torque (the per-mille base) in N-m: 0x6076, else can.rated_torque_nm, else
        0x6075 x can.torque_constant_nm_per_a, else one refusal naming them all."""
        p = self.params
        if self._has(C.RATED_TORQUE):
            rated_mnm = self._sdo_read(C.RATED_TORQUE)
            if rated_mnm <= 0:
                raise DriverError(f"drive rated torque 0x6076 is {rated_mnm} mN-m: set it with the vendor tool")
            rated = rated_mnm / 1000.0
            if p.rated_torque_nm and abs(rated - p.rated_torque_nm) > 0.005 * p.rated_torque_nm:
                raise DriverError(f"drive rated torque {rated:g} N-m differs from can.rated_torque_nm "
                                  f"{p.rated_torque_nm:g}: every torque would be mis-scaled")
            return rated
        if p.rated_torque_nm > 0:
            return p.rated_torque_nm
        if self._has(C.RATED_CURRENT) and p.torque_constant_nm_per_a > 0:
            ma = self._sdo_read(C.RATED_CURRENT)
            if ma <= 0:
                raise DriverError(f"drive rated current 0x6075 is {ma} mA: set it with the vendor tool")
            return ma / 1000.0 * p.torque_constant_nm_per_a
        raise DriverError(
            "no torque scale: the drive has no 0x6076 (motor rated torque), can.rated_torque_nm is 0 and "
            + ("can.torque_constant_nm_per_a is 0 (for 0x6075, motor rated current)" if self._has(C.RATED_CURRENT)
               else "it has no 0x6075 (motor rated current) either")
            + ": set can.rated_torque_nm to the torque 1000 per mille of 0x6071 means")

    def _velocity_units(self) -> None:
        """0x606C units from the drive's 0x60A9 (SI unit velocity) where it has one this driver
        decodes; else can.velocity_unit / can.velocity_scale."""
        p = self.params
        if not self._has(C.SI_UNIT_VELOCITY):
            return
        try:
            code = self._sdo_read(C.SI_UNIT_VELOCITY)
        except DriverError as e:
            log.warning("0x60A9 not readable (%s): velocity in can.velocity_unit", e)
            return
        unit = C.velocity_unit_from_si(code)
        if unit is None:
            log.warning("0x60A9 SI unit velocity 0x%08X not decoded here: velocity in can.velocity_unit %s x %g",
                        code, p.velocity_unit, p.velocity_scale)
            return
        if unit != (p.velocity_unit, p.velocity_scale):
            log.info("velocity actual 0x606C in %s x %g (from 0x60A9 = 0x%08X)", unit[0], unit[1], code)
            self.params = dataclasses.replace(p, velocity_unit=unit[0], velocity_scale=unit[1])

    def _mode_setup(self, mode: int) -> None:
        p = self.params
        if mode == C.MODE_PROFILE_TORQUE:
            if not self._has(C.TORQUE_SLOPE):
                log.warning("drive has no 0x6087 (torque slope): its own ramp applies in tq")
                return
            slope = p.torque_slope_permille_s or 0x7FFFFFFF
            self._sdo_write(C.TORQUE_SLOPE, self._encode(C.TORQUE_SLOPE, slope))
            got = self._sdo_read(C.TORQUE_SLOPE)
            if p.torque_slope_permille_s and got != p.torque_slope_permille_s:
                raise DriverError(f"torque slope 0x6087 reads {got}, wrote {p.torque_slope_permille_s}")
        else:
            if not self._has(C.INTERPOLATION_PERIOD, 1):
                log.warning("drive has no 0x60C2 (interpolation time period): cst on its own period")
                return
            period_s = 1.0 / p.cycle_hz
            exp = -3
            if self._has(C.INTERPOLATION_PERIOD, 2):
                if self.node.object_dictionary[C.INTERPOLATION_PERIOD][2].writable:  # type: ignore[index]
                    self._sdo_write(C.INTERPOLATION_PERIOD, struct.pack("<b", exp), sub=2, required=False)
                exp = self._sdo_read(C.INTERPOLATION_PERIOD, 2)
                exp = exp - 256 if exp > 127 else exp
            value = int(round(period_s / 10.0 ** exp))
            self._sdo_write(C.INTERPOLATION_PERIOD, self._encode(C.INTERPOLATION_PERIOD, value, 1), sub=1)
            got = self._sdo_read(C.INTERPOLATION_PERIOD, 1)
            if abs(got * 10.0 ** exp - period_s) > 0.01 * period_s:
                raise DriverError(f"interpolation time period 0x60C2 reads {got} x 10^{exp} s, the SYNC period "
                                  f"is {period_s:g} s")

    def _check_boot_emcy(self) -> None:
        with self._lock:
            code, self._boot_emcy_pending = self._boot_emcy_pending, None
        if code is not None:
            raise DriverError(f"drive sent EMCY 0x{code:04X} ({C.emcy_name(code)}) during boot and did not "
                              f"reset it (boot EMCYs: {', '.join(f'0x{c:04X}' for c, _ in self.boot_emcy)})")
        if self.boot_emcy:
            log.warning("CAN wheel: EMCYs during boot, reset by the drive: %s",
                        ", ".join(f"0x{c:04X} ({n})" for c, n in self.boot_emcy))

    def _configure_pdos(self) -> None:
        """Disable every PDO but RPDO1/TPDO1, map those two, read the mapping back over SDO."""
        nid = self.params.node_id
        used = {C.RPDO1_COMM, C.TPDO1_COMM}
        self.disabled_pdos = []
        try:
            for comm in (*range(0x1400, 0x1600), *range(0x1800, 0x1A00)):
                if comm in used or not self._has(comm, 1):
                    continue
                cob = self._sdo_read(comm, 1)
                if not cob & 0x80000000:
                    self._sdo_write(comm, struct.pack("<I", cob | 0x80000000), sub=1)
                    self.disabled_pdos.append(comm)
            # CiA 301 mapping procedure, each step over SDO: PDO invalid (COB-ID bit 31), transmission
            # type, mapping count 0, the entries, the count, PDO valid.
            for comm, cob, mapping in ((C.RPDO1_COMM, C.COB_RPDO1 + nid, C.RPDO1_MAPPING),
                                       (C.TPDO1_COMM, C.COB_TPDO1 + nid, C.TPDO1_MAPPING)):
                mp = comm + 0x200
                self._sdo_write(comm, struct.pack("<I", cob | 0x80000000), sub=1)
                self._sdo_write(comm, struct.pack("<B", C.PDO_TRANS_EVERY_SYNC), sub=2)
                self._sdo_write(mp, struct.pack("<B", 0), sub=0)
                for k, (index, sub, bits) in enumerate(mapping, start=1):
                    try:
                        self._sdo_write(mp, struct.pack("<I", (index << 16) | (sub << 8) | bits), sub=k)
                    except DriverError as e:
                        raise DriverError(f"{'RPDO' if comm == C.RPDO1_COMM else 'TPDO'}1 mapping did not take: "
                                          f"the drive refused 0x{index:04X} ({C.MAPPED_OBJECT_NAMES[index]}) in "
                                          f"0x{mp:04X}:{k:02X} ({e})") from e
                self._sdo_write(mp, struct.pack("<B", len(mapping)), sub=0)
                self._sdo_write(comm, struct.pack("<I", cob), sub=1)
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as e:
            self.counters["sdo_errors"] += 1
            raise DriverError(f"PDO mapping failed: {e}") from e
        if self.disabled_pdos:
            log.info("CAN wheel: disabled the drive's PDOs %s", ", ".join(f"0x{c:04X}" for c in self.disabled_pdos))
        for comm, cob, mapping in ((C.RPDO1_COMM, C.COB_RPDO1 + nid, C.RPDO1_MAPPING),
                                   (C.TPDO1_COMM, C.COB_TPDO1 + nid, C.TPDO1_MAPPING)):
            self._check_pdo(comm, cob, mapping)

    def _check_pdo(self, comm: int, cob: int, mapping: tuple[tuple[int, int, int], ...]) -> None:
        """Read one PDO back over SDO; refuse, naming the object, where the drive did not take it."""
        mp = comm + 0x200
        name = f"{'RPDO' if comm < C.TPDO1_COMM else 'TPDO'}{(comm & 0x1FF) + 1}"
        n = self._sdo_read(mp, 0)
        for k, (index, sub, bits) in enumerate(mapping, start=1):
            want = (index << 16) | (sub << 8) | bits
            got = self._sdo_read(mp, k) if k <= n else 0
            if got != want:
                raise DriverError(
                    f"{name} mapping did not take: 0x{mp:04X}:{k:02X} reads 0x{got:08X}, expected 0x{want:08X} "
                    f"(0x{index:04X} {C.MAPPED_OBJECT_NAMES.get(index, '')}, {bits} bits): the drive does not map "
                    f"0x{index:04X} into a PDO; set its mapping with the vendor tool or use a drive that can")
        if n != len(mapping):
            raise DriverError(f"{name} mapping did not take: 0x{mp:04X}:00 reads {n}, expected {len(mapping)}")
        got_cob = self._sdo_read(comm, 1)
        if got_cob & 0x80000000 or got_cob & 0x7FF != cob:
            raise DriverError(f"{name} COB-ID 0x{comm:04X}:01 reads 0x{got_cob:08X}, expected 0x{cob:03X} enabled")
        tt = self._sdo_read(comm, 2)
        if tt != C.PDO_TRANS_EVERY_SYNC:
            raise DriverError(f"{name} transmission type 0x{comm:04X}:02 reads {tt}, expected "
                              f"{C.PDO_TRANS_EVERY_SYNC} (every SYNC)")

    def _enable(self) -> None:
        deadline = time.monotonic() + self._boot_timeout_s
        prev_cw = 0
        state = C.State.NOT_READY_TO_SWITCH_ON
        while time.monotonic() < deadline:
            state = C.decode_statusword(self._sdo_read(C.STATUSWORD))
            if state == C.State.OPERATION_ENABLED:
                return
            cw = C.controlword_toward_enabled(state, prev_cw)
            if cw is None:
                time.sleep(0.005)           # NOT READY / FAULT REACTION end by themselves
                continue
            if state == C.State.FAULT:
                log.warning("CAN wheel: drive in FAULT at boot, fault reset (controlword 0x%04X)", cw)
            self._sdo_write(C.CONTROLWORD, struct.pack("<H", cw))
            prev_cw = cw
        raise DriverError(f"drive did not reach OPERATION ENABLED within {self._boot_timeout_s:g} s "
                          f"(last state: {C.state_name(state)})")

    # ----------------------------------------------------------------------------------------
    # cycle
    # ----------------------------------------------------------------------------------------
    def _cycle(self, t_s: float) -> None:
        p = self.params
        if self._stamp is not None:
            self._stamp.mark(t_s)
        with self._lock:
            if self._t_now_s is None:
                # Supervision starts with the first cycle.
                self._hb_rx_t_s = self._tpdo_t_s = t_s
            self._t_now_s = t_s
            self._supervise(t_s)
            early, self._early = self._early, None
            if (early is not None and abs(early[0] - t_s) <= 1e-9 and early[1] is self._cmd
                    and self._fault is None):
                cw, pm = early[2], early[3]           # this period's RPDO went out with the command
                send_rpdo = False
            else:
                cw, pm = self._output(t_s)
                send_rpdo = True
            self._note_demand(cw, pm)
            hb_due = t_s - self._hb_tx_t_s >= p.heartbeat_period_s - 1e-9
            if hb_due:
                self._hb_tx_t_s = t_s
            gen = self._tpdo_count
            self._sync_t_s = t_s
            wait = not self.threaded and (self._missed_in_row < _MISSED_BEFORE_NO_WAIT or not self.lockstep)
        if hb_due and self._tx(C.COB_HEARTBEAT + p.master_node_id, bytes([C.NMT_OPERATIONAL])):
            self.counters["heartbeat_tx"] += 1
        if send_rpdo and self._tx(C.COB_RPDO1 + p.node_id, C.encode_rpdo1(cw, pm)):
            self.counters["rpdo_tx"] += 1
        if self._tx(C.COB_SYNC, b""):
            self.counters["sync_tx"] += 1
        if wait:
            bound = self._lockstep_wait_s if self._missed_in_row == 0 else min(_MISSED_WAIT_S,
                                                                                  self._lockstep_wait_s)
            if not self.lockstep:
                bound = 0.5 / p.cycle_hz
            deadline = time.monotonic() + bound
            with self._tpdo_cond:
                while self._tpdo_count == gen:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._tpdo_cond.wait(left)
        if not self.threaded:
            with self._lock:
                self._missed_in_row = 0 if self._tpdo_count != gen else self._missed_in_row + 1

    def _output(self, t_s: float) -> tuple[int, int]:
        """(controlword, target torque per mille) for this cycle."""
        if self._fault is not None:
            self._fault_cycles += 1
            return (C.CW_ENABLE_OPERATION if self._fault_cycles == 1 else C.CW_SHUTDOWN), 0
        cmd = self._cmd
        if cmd is None or not cmd.enable:
            return C.CW_ENABLE_OPERATION, 0
        torque = cmd.torque_nm + cmd.electronics_dither_nm(t_s)
        if not math.isfinite(torque):
            self.counters["rejected"] += 1
            return C.CW_ENABLE_OPERATION, 0
        lim = self.params.torque_limit_nm
        if abs(torque) > lim:
            self.counters["clamped"] += 1
            torque = math.copysign(lim, torque)
        pm = C.torque_nm_to_permille(torque, self.rated_torque_nm)
        # Second clamp in the per-mille domain: rounding must not cross the limit (DRV-001).
        pm = max(-self.max_permille, min(self.max_permille, pm))
        return C.CW_ENABLE_OPERATION, pm

    def _set_fault(self, reason: str) -> bool:
        if not super()._set_fault(reason):
            return False
        self._fault_cycles = 0           # zero torque for one cycle from now, then disable
        return True

    def _on_bus_error(self, exc: Exception) -> None:
        """From the notifier thread, which goes on calling ``recv`` until ``stop()``: one warning,
        then counted; the pause keeps a dead bus from spinning the thread."""
        n = self.counters.get("bus_errors", 0) + 1
        self.counters["bus_errors"] = n
        if n == 1:
            log.warning("CAN bus receive failed: %s", exc)
        with self._lock:
            self._set_fault("bus_error")
        time.sleep(0.1)

    def _tx(self, cob_id: int, data: bytes, must: bool = False) -> bool:
        net = self._network
        try:
            if net is None:
                raise RuntimeError("not connected")
            net.send_message(cob_id, data)
            self._send_fail_row = 0
            return True
        except (can.CanError, RuntimeError, OSError, ValueError) as e:
            self.counters["send_errors"] += 1
            self._send_fail_row += 1
            if must:
                raise DriverError(f"CAN send 0x{cob_id:03X} failed: {e}") from e
            log.debug("CAN send 0x%03X failed: %s", cob_id, e)
            if self._send_fail_row >= 10:
                with self._lock:
                    self._set_fault("bus_error")
            return False

    # ----------------------------------------------------------------------------------------
    # reception (notifier thread)
    # ----------------------------------------------------------------------------------------
    def _on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id in self._shared_cobs and not msg.is_extended_id and not msg.is_error_frame:
            return
        if self._on_drive_frame(msg):
            return
        if msg.arbitration_id != C.COB_SDO_TX + self.params.node_id:     # canopen's SDO client has it
            self._count_unexpected(msg)

    def _classify_emcy(self, code: int, register: int) -> None:
        """As the receiver's (error reset, informational, fatal), but during boot: every EMCY is kept
        in ``boot_emcy``, and a fatal one is held until the drive resets it (an error reset EMCY);
        ``start()`` reports what is left."""
        booting = not self._cycling and self._t_now_s is None
        if booting:
            self.boot_emcy.append((code, C.emcy_name(code)))
        if C.is_error_reset(code):
            self._boot_emcy_pending = None
        elif booting and not C.emcy_matches(code, self._emcy_informational()):
            log.warning("EMCY 0x%04X (%s) during boot, error register 0x%02X", code, C.emcy_name(code), register)
            self._boot_emcy_pending = code
            return
        super()._classify_emcy(code, register)

    def _on_tpdo(self, data: bytes) -> None:
        self._rx_statusword = data[0] | data[1] << 8 if len(data) == C.TPDO1_DLC else 0
        super()._on_tpdo(data)
        # cst: statusword bit 12 set = the drive follows the cyclic command; three SYNCs in a row
        # without it while enabled is a fault (the torque on the wire is not the one applied).
        if self.params.mode != "cst" or not self._cycling or len(data) != C.TPDO1_DLC:
            return
        sw = C.decode_tpdo1(data)[0]
        with self._lock:
            if C.decode_statusword(sw) != C.State.OPERATION_ENABLED or sw & C.SW_FOLLOWS_COMMAND:
                self._follow_missed = 0
                return
            self._follow_missed += 1
            self.counters["not_following"] += 1
            if self._follow_missed >= 3:
                self._set_fault("drive_not_following")

    def _check_reenabled(self, state: C.State, tq_actual_pm: int) -> None:
        """A drive that left OPERATION ENABLED between two SYNCs and was put back by the cyclic
        controlword before its TPDO (``DriveReceiver._check_reenabled``: the zero torque actual under
        a demand) is a latched fault here, ``drive_disabled_unseen``: its torque must not come back
        unseen. Not where the drive's statusword shows an internal limit (bit 11: its own limit, the
        speed limit, took the torque), which is counted only."""
        n = self.counters["reenabled_unseen"]
        super()._check_reenabled(state, tq_actual_pm)
        if self.counters["reenabled_unseen"] != n and not self._rx_statusword & C.SW_INTERNAL_LIMIT:
            self._set_fault("drive_disabled_unseen")

    def _emcy_received(self, msg: can.Message, data: bytes) -> None:
        self.node.emcy.on_emcy(msg.arbitration_id, data, msg.timestamp)

    def _heartbeat_received(self, msg: can.Message, data: bytes) -> None:
        self.node.nmt.on_heartbeat(msg.arbitration_id, data, msg.timestamp)

    # ----------------------------------------------------------------------------------------
    def _close_bus(self) -> None:
        close_master_bus(self)
