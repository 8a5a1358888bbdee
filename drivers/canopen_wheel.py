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

Supervision (each a latched fault; the first one is kept in ``fault``):
``heartbeat_lost`` (no drive heartbeat for heartbeat_timeout_s), ``tpdo_timeout`` (no TPDO1
for tpdo_timeout_s), ``emcy:0xXXXX`` (any EMCY but error reset), ``drive_fault`` (statusword
FAULT / FAULT REACTION ACTIVE), ``drive_disabled`` (drive left OPERATION ENABLED by itself),
``drive_reset`` / ``drive_not_operational`` (heartbeat state), ``malformed_frames`` and
``unexpected_frames`` (error density: ``malformed_limit`` / ``unexpected_limit`` within one
second of mission time; single bad frames are only counted), ``bus_error`` (10 sends failed in
a row). On a fault the driver sends zero torque for one cycle with the drive enabled, then the
SHUTDOWN controlword with zero torque for as long as it cycles.

Requirements: DRV-001 torque clamped to torque_limit_nm and re-clamped in the per-mille domain
before encoding; DRV-002 ``enable=False`` or a non-finite setpoint gives zero torque;
DRV-003 supervision faults end with zero torque on the wire; DRV-004 malformed or unexpected
frames are counted and never raise; DRV-005 ``stop()`` is orderly and idempotent.

Listen-only mode (``listen_only=True``, for the replay of raw CAN logs): ``start()`` only opens
the bus and listens; there is no NMT or SDO boot, no SYNC, RPDO or heartbeat is ever sent, and
``cycle_once`` is refused. Every frame is handled by the same TPDO1 / EMCY / heartbeat code as in
a live session, with the frame's own timestamp as mission time (the sender keeps the logged
times: python-can ``virtual`` with ``preserve_timestamps=True``). The master's traffic that a live
driver sends itself is read, not counted as unexpected: a SYNC starts a drive cycle (the
supervision of the live cycle runs there, and the TPDO1 that follows is stamped with the SYNC's
time), an RPDO1 gives the target torque that was on the wire (a controlword other than ENABLE
OPERATION ends the cycling, as ``stop()`` does), NMT, SDO requests and the master's heartbeat are
counted in ``listen_counters``. ``frames_seen`` / ``wait_frames(n)`` tell when the notifier thread
has handled the frames sent so far; ``on_sample(tach, torque)`` and ``on_target(t_s, controlword,
torque_nm)`` (optional) see every decoded TPDO1 and RPDO1.
"""
from __future__ import annotations

import copy
import logging
import math
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError
from rwdither.fsw.config import ConfigError, build_table, choice, integer, num, text
from rwdither.fsw.interfaces import SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

log = logging.getLogger(__name__)

LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc")


@dataclass(frozen=True)
class CanBusParams:
    """The CAN wheel bus and the CiA 402 drive on it (config section ``can``)."""

    interface: str = text(doc="python-can interface: virtual, socketcan, slcan, pcan, ...")
    channel: str = text(doc="python-can channel: vcan0, /dev/ttyACM0, PCAN_USBBUS1, ...")
    bitrate: int = integer(ge=10_000, le=1_000_000, doc="CAN bit rate, bit/s")
    node_id: int = integer(ge=1, le=127, doc="drive node id")
    master_node_id: int = integer(ge=1, le=127, doc="our node id (heartbeat producer)")
    cycle_hz: float = num(ge=20, le=200, doc="SYNC / PDO cycle frequency")
    mode: str = choice("cst", "tq", doc="cst: cyclic synchronous torque (10); tq: profile torque (4)")
    rated_torque_nm: float = num(ge=0, doc="expected motor rated torque 0x6076; 0 = take the drive's")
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
        if self.can_log_path and Path(self.can_log_path).suffix.lower() not in LOG_SUFFIXES:
            raise ConfigError(f"{path}.can_log_path: must end in one of {', '.join(LOG_SUFFIXES)}, "
                              f"got {self.can_log_path!r}")


#: A complete ``can`` section for the emulated drive (``rwdither emulate``) on a virtual bus.
DEFAULT_CAN: dict[str, Any] = {
    "interface": "virtual",
    "channel": "rwdither",
    "bitrate": 500_000,
    "node_id": 5,
    "master_node_id": 1,
    "cycle_hz": 100.0,
    "mode": "cst",
    "rated_torque_nm": 0.5,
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

    def __init__(self, clock: Any) -> None:
        self._clock = clock
        self._marks: deque[tuple[float, float]] = deque(maxlen=256)
        self._n: dict[float, int] = {}

    def mark(self, t_s: float) -> None:
        self._marks.append((time.time(), t_s))

    def __call__(self, wall_s: float) -> float:          # called under the logger's lock
        t = None
        for wall, tm in reversed(self._marks):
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
    def __init__(self, owner: "CanopenWheel") -> None:
        self._owner = owner

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self._owner._on_frame(msg)
        except Exception:      # a receive thread must survive any frame
            self._owner.counters["malformed"] += 1
            log.exception("frame handling failed")
        finally:
            if self._owner.listen_only:
                self._owner._frame_done()

    def stop(self) -> None:
        pass


class _Density:
    """Events within the last ``window_s`` of mission time."""

    def __init__(self, limit: int, window_s: float = 1.0) -> None:
        self.limit, self.window_s = limit, window_s
        self._t: deque[float] = deque()

    def add(self, t_s: float) -> bool:
        self._t.append(t_s)
        while self._t and self._t[0] < t_s - self.window_s:
            self._t.popleft()
        return len(self._t) >= self.limit


_RPDO = struct.Struct("<Hh")        # controlword, target torque (per mille)
_TPDO = struct.Struct("<Hih")       # statusword, velocity actual, torque actual (per mille)
_EMCY = struct.Struct("<HB5s")
_MISSED_BEFORE_NO_WAIT = 3


class CanopenWheel:
    """A CiA 402 torque drive as a ``drivers.base.WheelBackend``.

    ``params``: validated ``CanBusParams``. ``tach_format``: the tachometer word the velocity
    is re-quantized to. ``clock``: mission time (``MonotonicClock`` when ``threaded``; with
    ``threaded=False`` the caller runs ``cycle_once(t_s)`` with its own time). ``bus``: a
    python-can bus to use instead of opening one from ``params`` (it is not shut down by
    ``stop()``). ``malformed_limit`` / ``unexpected_limit``: frames per second of mission time
    that make a fault. ``boot_timeout_s``: wall-time bound of the CiA 402 enable sequence.
    ``lockstep_wait_s``: wall-time bound of the wait for the TPDO in ``cycle_once`` (default
    ``max(tpdo_timeout_s, 0.25)``): it only keeps lockstep runs deterministic on a host that
    stalls threads for tens of ms; supervision runs on mission time regardless.
    ``listen_only``: decode a bus (a replayed raw CAN log) without ever transmitting (module
    docstring); needs ``params.rated_torque_nm`` (the drive's 0x6076 is not read).
    """

    def __init__(self, params: CanBusParams, tach_format: TachFormat, clock: Any, threaded: bool = True,
                 bus: can.BusABC | None = None, *, eds_path: str | None = None, malformed_limit: int = 5,
                 unexpected_limit: int = 50, boot_timeout_s: float = 2.0,
                 lockstep_wait_s: float | None = None, listen_only: bool = False) -> None:
        self.params = params
        self.listen_only = bool(listen_only)
        self.listen_counters: dict[str, int] = {k: 0 for k in (
            "sync", "rpdo", "nmt", "sdo_rx", "master_heartbeat")}
        self.last_target: tuple[float, int, float] | None = None      # t_s, controlword, torque_nm
        self.on_sample: Any = None
        self.on_target: Any = None
        self.frames_seen = 0
        self._frames_cond = threading.Condition()
        self.tach_format = tach_format
        self.clock = clock
        self.threaded = threaded
        self._bus_in = bus
        self._eds = eds_path or _default_eds()
        self._boot_timeout_s = boot_timeout_s
        self._lockstep_wait_s = (max(params.tpdo_timeout_s, 0.25) if lockstep_wait_s is None
                                 else float(lockstep_wait_s))
        self.counters: dict[str, int] = {k: 0 for k in (
            "tpdo_rx", "tpdo_timeouts", "emcy", "malformed", "unexpected", "heartbeat_lost",
            "sdo_errors", "cycles", "clamped", "rpdo_tx", "sync_tx", "heartbeat_tx", "heartbeat_rx",
            "overruns", "send_errors", "error_frames", "rejected", "commands", "cycle_errors")}
        self.fault_history: list[tuple[float, str]] = []
        self._malformed = _Density(malformed_limit)
        self._unexpected = _Density(unexpected_limit)
        self._lock = threading.RLock()
        self._tpdo_cond = threading.Condition(self._lock)
        self._network: _MasterNetwork | None = None
        self._bus: can.BusABC | None = None
        self._can_log: _LockedLogger | None = None
        self._stamp: _ClockStamp | None = None
        self._thread: threading.Thread | None = None
        self._stop_evt = threading.Event()
        self._reset_state()

    def _reset_state(self) -> None:
        self._started = False
        self._cycling = False
        self._fault: str | None = None
        self._fault_cycles = 0
        self._cmd: WheelCommand | None = None
        self._t_now_s: float | None = None
        self._sync_t_s = 0.0
        self._sample: tuple[float, int, int, int, int] | None = None   # t_s, sw, vel, tq, seq
        self._tpdo_count = 0
        self._tpdo_t_s = 0.0
        self._tpdo_stale = False
        self._missed_in_row = 0
        self._hb_rx_t_s = 0.0
        self._hb_stale = False
        self._hb_tx_t_s = -math.inf
        self._send_fail_row = 0
        self._sync_seen = False
        self.rated_torque_nm = self.params.rated_torque_nm
        self.max_permille = 0

    # ----------------------------------------------------------------------------------------
    # WheelBackend
    # ----------------------------------------------------------------------------------------
    @property
    def fault(self) -> str | None:
        return self._fault

    @property
    def drive_state(self) -> C.State | None:
        """CiA 402 state from the latest TPDO1 statusword (None before the first)."""
        s = self._sample
        return None if s is None else C.decode_statusword(s[1])

    @property
    def drive_rate_rad_s(self) -> float | None:
        """Latest velocity actual in rad/s, before re-quantization to the tach word."""
        s = self._sample
        if s is None:
            return None
        return C.decode_velocity(s[2], self.params.velocity_unit, self.params.velocity_scale)

    def start(self) -> None:
        """Boot the drive to OPERATION ENABLED and start cycling (own thread if ``threaded``).

        NMT pre-operational -> SDO: device type check, rated torque 0x6076, max torque 0x6072,
        mode 0x6060 (read back 0x6061), cycle period 0x1006, RPDO1/TPDO1 mapping, heartbeat
        producer 0x1017 and consumer 0x1016 -> NMT start -> CiA 402 enable sequence over SDO
        (fault reset if needed). Raises DriverError (cause kept) and releases the bus on failure.
        """
        if self._started:
            return
        if self.listen_only:
            self._start_listening()
            return
        self._reset_state()
        self._stop_evt.clear()
        self._guarded(lambda: (self._open(), self._boot()), "CAN wheel boot failed")
        self._started = True
        self._cycling = True
        if self.threaded:
            self._thread = threading.Thread(target=self._run, name="canopen-wheel-cycle", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Zero torque, disable (disable operation, shutdown), NMT pre-operational, close the log
        and the bus. Idempotent; never raises. Listen-only: only closes the bus."""
        if not self._started or self.listen_only:
            self._started = False
            self._close_bus()
            return
        self._started = False
        self._stop_evt.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._cycling = False
        p = self.params
        try:
            # Zero torque with the power stage still on for one period, then disable operation:
            # the drive never sees a torque step from the power stage switching off under load.
            for cw in (C.CW_ENABLE_OPERATION, C.CW_DISABLE_OPERATION):
                self._tx(C.COB_RPDO1 + p.node_id, _RPDO.pack(cw, 0))
                self._tx(C.COB_SYNC, b"")
            self._sdo_write(C.CONTROLWORD, struct.pack("<H", C.CW_SHUTDOWN), required=False)
            self._tx(C.COB_NMT, bytes([0x80, p.node_id]))      # NMT enter pre-operational
        except Exception as e:                                 # stop() must not raise
            log.warning("CAN wheel stop: %s", e)
        self._close_bus()

    def read_tach(self) -> TachSample:
        with self._lock:
            s = self._sample
            now = max(self._t_now_s or 0.0, self.clock.now_s())
        if s is None:
            return TachSample(now, 0, 0, 0, SampleStatus.TIMEOUT)
        t_s, sw, vel, _tq, seq = s
        rate = C.decode_velocity(vel, self.params.velocity_unit, self.params.velocity_scale)
        counts, sign = self.tach_format.encode(rate)
        if now - t_s > self.params.tpdo_timeout_s + 1e-9:
            status = SampleStatus.TIMEOUT
        elif C.decode_statusword(sw) in (C.State.FAULT, C.State.FAULT_REACTION_ACTIVE):
            status = SampleStatus.ERROR
        else:
            status = SampleStatus.OK
        return TachSample(t_s, counts, sign, seq, status)

    def read_drive_torque(self) -> TorqueSample | None:
        """Torque actual 0x6077 (per mille x rated) over the drive period before the sample."""
        with self._lock:
            s = self._sample
            now = max(self._t_now_s or 0.0, self.clock.now_s())
        if s is None:
            return None
        t_s, sw, _vel, tq, seq = s
        status = SampleStatus.TIMEOUT if now - t_s > self.params.tpdo_timeout_s + 1e-9 else SampleStatus.OK
        return TorqueSample(t_s, C.permille_to_torque_nm(tq, self.rated_torque_nm), seq, status)

    def write_command(self, cmd: WheelCommand) -> None:
        with self._lock:
            self._cmd = cmd
            self.counters["commands"] += 1

    def cycle_once(self, t_s: float) -> None:
        """Lockstep: one drive cycle at mission time ``t_s``; returns once the TPDO answering
        this cycle's SYNC arrived (at most ``lockstep_wait_s`` of wall time; no wait after three
        unanswered cycles in a row, until the drive answers again)."""
        if self.threaded:
            raise DriverError("cycle_once is for lockstep use (threaded=False)")
        if self.listen_only:
            raise DriverError("cycle_once: a listen-only CAN wheel never transmits")
        if not self._cycling:
            raise DriverError("CAN wheel not started")
        self._cycle(float(t_s))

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

    def _open(self, notifier_cycle_s: float | None = None) -> None:
        p = self.params
        if self._bus_in is not None:
            self._bus = self._bus_in
        else:
            kw: dict[str, Any] = {"interface": p.interface, "channel": p.channel}
            if p.interface == "virtual":
                kw["receive_own_messages"] = False
            else:
                kw["bitrate"] = p.bitrate
            try:
                self._bus = can.Bus(**kw)
            except Exception as e:
                raise DriverError(f"cannot open CAN {p.interface}:{p.channel}: {e}") from e
        net = _MasterNetwork(self._bus)
        net.listeners.append(_FrameListener(self))
        if p.can_log_path:
            self._stamp = None if self.threaded else _ClockStamp(self.clock)
            self._can_log = _LockedLogger(p.can_log_path, self._stamp)
            net.listeners.append(self._can_log)
            net.tx_listener = self._can_log
        self.node = canopen.RemoteNode(p.node_id, self._eds)
        net.add_node(self.node)
        # Heartbeat and EMCY are parsed here with length checks (canopen's handlers would raise
        # on a short frame); the valid ones are passed on to canopen's consumers.
        net.unsubscribe(C.COB_HEARTBEAT + p.node_id, self.node.nmt.on_heartbeat)
        net.unsubscribe(C.COB_EMCY + p.node_id, self.node.emcy.on_emcy)
        self._network = net
        if notifier_cycle_s is not None:
            net.NOTIFIER_CYCLE = notifier_cycle_s
        net.connect()

    def _sdo_read(self, index: int, sub: int = 0) -> int:
        try:
            return self.node.sdo[index][sub].raw if sub else self.node.sdo[index].raw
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

    def _boot(self) -> None:
        p = self.params
        nid = p.node_id
        self._tx(C.COB_NMT, bytes([0x80, nid]), must=True)              # pre-operational
        dev = self._sdo_read(C.DEVICE_TYPE)
        if dev & 0xFFFF != 402:
            raise DriverError(f"node {nid} is not a CiA 402 drive (device type 0x{dev:08X})")
        rated_mnm = self._sdo_read(C.RATED_TORQUE)
        if rated_mnm <= 0:
            raise DriverError(f"drive rated torque 0x6076 is {rated_mnm} mN-m")
        rated = rated_mnm / 1000.0
        if p.rated_torque_nm and abs(rated - p.rated_torque_nm) > 0.005 * p.rated_torque_nm:
            raise DriverError(f"drive rated torque {rated:g} N-m differs from can.rated_torque_nm "
                              f"{p.rated_torque_nm:g}: every torque would be mis-scaled")
        self.rated_torque_nm = rated
        self.max_permille = C.max_permille_within(p.torque_limit_nm, rated)
        if self.max_permille < 1:
            raise DriverError(f"torque limit {p.torque_limit_nm:g} N-m is below one per mille of {rated:g}")
        # The drive's own limit is a second line behind the driver clamp; not every drive has it.
        self._sdo_write(C.MAX_TORQUE, struct.pack("<H", min(0xFFFF, self.max_permille)), required=False)
        mode = C.MODES[p.mode]
        self._sdo_write(C.MODES_OF_OPERATION, struct.pack("<b", mode))
        shown = self._sdo_read(C.MODES_OF_OPERATION_DISPLAY)
        if shown != mode:
            raise DriverError(f"drive shows mode {shown}, asked for {mode} ({p.mode})")
        self._sdo_write(C.CYCLE_PERIOD, struct.pack("<I", int(round(1e6 / p.cycle_hz))), required=False)
        self._configure_pdos()
        self._sdo_write(C.HEARTBEAT_PRODUCER, struct.pack("<H", int(round(p.heartbeat_period_s * 1000))))
        consumer = (p.master_node_id << 16) | min(0xFFFF, int(round(p.heartbeat_timeout_s * 1000)))
        self._sdo_write(C.HEARTBEAT_CONSUMER, struct.pack("<I", consumer), sub=1, required=False)
        self._sdo_write(C.TARGET_TORQUE, struct.pack("<h", 0))
        self._tx(C.COB_NMT, bytes([0x01, nid]), must=True)              # start
        self._enable()
        log.info("CAN wheel: node %d OPERATION ENABLED, mode %s, rated %.3f N-m, limit %d per mille",
                 nid, p.mode, rated, self.max_permille)

    def _configure_pdos(self) -> None:
        nid = self.params.node_id
        try:
            for pdo_map, cob, mapping in ((self.node.rpdo[1], C.COB_RPDO1 + nid, C.RPDO1_MAPPING),
                                          (self.node.tpdo[1], C.COB_TPDO1 + nid, C.TPDO1_MAPPING)):
                pdo_map.clear()
                for index, sub, bits in mapping:
                    pdo_map.add_variable(index, sub, bits)
                pdo_map.cob_id = cob
                pdo_map.trans_type = 1          # synchronous, every SYNC
                pdo_map.enabled = True
                pdo_map.save()
                # TPDO1 is parsed by _on_frame (length-checked); canopen's copy is not needed.
                self._network.unsubscribe(cob, pdo_map.on_message)
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as e:
            self.counters["sdo_errors"] += 1
            raise DriverError(f"PDO mapping failed: {e}") from e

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
    def _run(self) -> None:
        period = 1.0 / self.params.cycle_hz
        t_next = self.clock.now_s()
        while not self._stop_evt.is_set():
            try:
                self._cycle(t_next)
            except Exception:
                self.counters["cycle_errors"] += 1
                log.exception("CAN wheel cycle failed")
            t_next += period
            now = self.clock.now_s()
            if now >= t_next:
                # Overrun: skip whole periods (never burst to catch up).
                missed = int((now - t_next) // period) + 1
                self.counters["overruns"] += missed
                t_next += missed * period
            self.clock.sleep_until(t_next)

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
            cw, pm = self._output(t_s)
            hb_due = t_s - self._hb_tx_t_s >= p.heartbeat_period_s - 1e-9
            if hb_due:
                self._hb_tx_t_s = t_s
            gen = self._tpdo_count
            self._sync_t_s = t_s
            wait = not self.threaded and self._missed_in_row < _MISSED_BEFORE_NO_WAIT
        if hb_due and self._tx(C.COB_HEARTBEAT + p.master_node_id, bytes([C.NMT_OPERATIONAL])):
            self.counters["heartbeat_tx"] += 1
        if self._tx(C.COB_RPDO1 + p.node_id, _RPDO.pack(cw, pm)):
            self.counters["rpdo_tx"] += 1
        if self._tx(C.COB_SYNC, b""):
            self.counters["sync_tx"] += 1
        if wait:
            deadline = time.monotonic() + self._lockstep_wait_s
            with self._tpdo_cond:
                while self._tpdo_count == gen:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._tpdo_cond.wait(left)
        if not self.threaded:
            with self._lock:
                self._missed_in_row = 0 if self._tpdo_count != gen else self._missed_in_row + 1
        self.counters["cycles"] += 1

    def _supervise(self, t_s: float) -> None:
        p = self.params
        if t_s - self._hb_rx_t_s > p.heartbeat_timeout_s + 1e-9:
            if not self._hb_stale:
                self._hb_stale = True
                self.counters["heartbeat_lost"] += 1
                self._set_fault("heartbeat_lost")
        if t_s - self._tpdo_t_s > p.tpdo_timeout_s + 1e-9:
            if not self._tpdo_stale:
                self._tpdo_stale = True
                self.counters["tpdo_timeouts"] += 1
                self._set_fault("tpdo_timeout")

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

    def _set_fault(self, reason: str) -> None:
        t = self._t_now_s if self._t_now_s is not None else 0.0
        if self._fault is not None and any(r == reason for _, r in self.fault_history):
            return                       # a condition that persists is reported once
        self.fault_history.append((t, reason))
        del self.fault_history[:-20]
        if self._fault is None:
            self._fault = reason
            self._fault_cycles = 0
            log.error("CAN wheel fault at t=%.3f s: %s (zero torque, then disable)", t, reason)
        else:
            log.info("CAN wheel: further fault %s (latched: %s)", reason, self._fault)

    def _tx(self, cob_id: int, data: bytes, must: bool = False) -> bool:
        net = self._network
        if self.listen_only:                    # never reached: listen-only paths do not send
            return False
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
        if self.listen_only and self._on_logged_frame(msg):
            return
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            return
        nid = self.params.node_id
        cob = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame:
            self._count_unexpected(msg)
        elif cob == C.COB_TPDO1 + nid:
            self._on_tpdo(bytes(msg.data))
        elif cob == C.COB_EMCY + nid:
            self._on_emcy(msg)
        elif cob == C.COB_HEARTBEAT + nid:
            self._on_heartbeat(msg)
        elif cob == C.COB_SDO_TX + nid:
            pass                                # canopen's SDO client has it
        else:
            self._count_unexpected(msg)

    def _count_malformed(self, what: str, msg_data: bytes) -> None:
        with self._lock:
            self.counters["malformed"] += 1
            log.warning("malformed %s frame (%d bytes: %s)", what, len(msg_data), msg_data.hex())
            if self._malformed.add(self._t_now_s or 0.0):
                self._set_fault("malformed_frames")

    def _count_unexpected(self, msg: can.Message) -> None:
        with self._lock:
            self.counters["unexpected"] += 1
            n = self.counters["unexpected"]
            if n <= 10 or n % 1000 == 0:          # throttled: a foreign node may talk a lot
                log.info("unexpected frame 0x%X (%d so far)", msg.arbitration_id, n)
            if self._unexpected.add(self._t_now_s or 0.0):
                self._set_fault("unexpected_frames")

    def _on_tpdo(self, data: bytes) -> None:
        if len(data) != C.TPDO1_DLC:
            self._count_malformed("TPDO1", data)
            return
        sw, vel, tq = _TPDO.unpack(data)
        with self._tpdo_cond:
            self._tpdo_count += 1
            self.counters["tpdo_rx"] += 1
            self._sample = (self._sync_t_s, sw, vel, tq, self._tpdo_count)
            self._tpdo_t_s = self._sync_t_s
            self._tpdo_stale = False
            state = C.decode_statusword(sw)
            if self._cycling:
                if state in (C.State.FAULT, C.State.FAULT_REACTION_ACTIVE):
                    self._set_fault("drive_fault")
                elif state != C.State.OPERATION_ENABLED and self._fault is None:
                    self._set_fault("drive_disabled")
            self._tpdo_cond.notify_all()

    def _on_emcy(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        if len(data) != 8:
            self._count_malformed("EMCY", data)
            return
        code, register, _extra = _EMCY.unpack(data)
        with self._lock:
            self.counters["emcy"] += 1
            if code & 0xFF00 == 0:
                log.info("EMCY error reset from node %d", self.params.node_id)
            else:
                log.warning("EMCY 0x%04X (%s), error register 0x%02X", code, C.emcy_name(code), register)
                self._set_fault(C.fault_reason_for_emcy(code))
        self.node.emcy.on_emcy(msg.arbitration_id, data, msg.timestamp)

    def _on_heartbeat(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        if len(data) != 1:
            self._count_malformed("heartbeat", data)
            return
        state = data[0] & 0x7F
        with self._lock:
            self.counters["heartbeat_rx"] += 1
            self._hb_rx_t_s = self._t_now_s if self._t_now_s is not None else 0.0
            self._hb_stale = False
            if self._cycling and state != C.NMT_OPERATIONAL:
                self._set_fault("drive_reset" if state == C.NMT_BOOTUP else "drive_not_operational")
        self.node.nmt.on_heartbeat(msg.arbitration_id, data, msg.timestamp)

    # ----------------------------------------------------------------------------------------
    # listen-only decoding (replay of raw CAN logs)
    # ----------------------------------------------------------------------------------------
    def _start_listening(self) -> None:
        if not self.params.rated_torque_nm:
            raise DriverError("listen-only CAN wheel: can.rated_torque_nm must be set (the drive's rated "
                              "torque 0x6076 is not read without the SDO boot)")
        self._reset_state()
        self._stop_evt.clear()
        with self._frames_cond:
            self.frames_seen = 0
        self._guarded(lambda: self._open(notifier_cycle_s=0.01), "CAN wheel (listen-only) failed to open the bus")
        self._started = True

    def _frame_done(self) -> None:
        with self._frames_cond:
            self.frames_seen += 1
            self._frames_cond.notify_all()

    def wait_frames(self, n: int, timeout_s: float = 5.0) -> bool:
        """Listen-only: wait (wall time) until ``n`` frames were handled; -> whether they were."""
        deadline = time.monotonic() + timeout_s
        with self._frames_cond:
            while self.frames_seen < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._frames_cond.wait(left)
        return True

    def _on_logged_frame(self, msg: can.Message) -> bool:
        """Listen-only: the frame's time becomes mission time; the master's own traffic and the
        TPDO1 are handled here (True), everything else by the live path (False)."""
        t = float(msg.timestamp)
        with self._lock:
            self._t_now_s = t
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return False
        p = self.params
        nid = p.node_id
        cob = msg.arbitration_id
        data = bytes(msg.data)
        if cob == C.COB_SYNC:
            with self._lock:
                self.listen_counters["sync"] += 1
                if not self._sync_seen:
                    # the first SYNC is the first drive cycle: supervision starts (as _cycle)
                    self._sync_seen = True
                    self._hb_rx_t_s = self._tpdo_t_s = t
                    self._cycling = True
                self._supervise(t)
                self._sync_t_s = t
        elif cob == C.COB_TPDO1 + nid:
            n = self._tpdo_count
            self._on_tpdo(data)
            cb = self.on_sample
            if cb is not None and self._tpdo_count != n:
                cb(self.read_tach(), self.read_drive_torque())
        elif cob == C.COB_RPDO1 + nid:
            if len(data) != _RPDO.size:
                self._count_malformed("RPDO1", data)
                return True
            cw, pm = _RPDO.unpack(data)
            torque = C.permille_to_torque_nm(pm, self.rated_torque_nm)
            with self._lock:
                self.listen_counters["rpdo"] += 1
                self.last_target = (t, cw, torque)
                if cw != C.CW_ENABLE_OPERATION:
                    self._cycling = False       # the master disables the drive: stop() or fault reaction
            cb = self.on_target
            if cb is not None:
                cb(t, cw, torque)
        elif cob == C.COB_NMT:
            with self._lock:
                self.listen_counters["nmt"] += 1
        elif cob == C.COB_SDO_RX + nid:
            with self._lock:
                self.listen_counters["sdo_rx"] += 1
        elif cob == C.COB_HEARTBEAT + p.master_node_id:
            if len(data) != 1:
                self._count_malformed("master heartbeat", data)
                return True
            with self._lock:
                self.listen_counters["master_heartbeat"] += 1
        else:
            return False
        return True

    # ----------------------------------------------------------------------------------------
    def _close_bus(self) -> None:
        net, self._network = self._network, None
        if net is not None:
            if net.notifier is not None:
                net.notifier.stop(canopen.Network.NOTIFIER_SHUTDOWN_TIMEOUT)   # stops the log too
            # RemoteNode.remove_network unsubscribes the handlers _open() took off.
            nid = self.params.node_id
            net.subscribe(C.COB_HEARTBEAT + nid, self.node.nmt.on_heartbeat)
            net.subscribe(C.COB_EMCY + nid, self.node.emcy.on_emcy)
            try:
                del net[nid]
            except (KeyError, ValueError):
                pass
        if self._can_log is not None:
            self._can_log.stop()
            self._can_log = None
        if self._bus is not None and self._bus is not self._bus_in:
            try:
                self._bus.shutdown()
            except Exception as e:       # closing a dead adapter
                log.debug("bus shutdown: %s", e)
        self._bus = None


def _default_eds() -> str:
    from importlib import resources
    return str(resources.files("rwdither.configs").joinpath("rwdither_drive.eds"))
