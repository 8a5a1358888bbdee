"""The receive side of the CiA 402 wheel master, and a listen-only decoder of CAN traffic.

``DriveReceiver`` is what a master makes of one drive's frames, on mission time, holding no
bus: TPDO1 (length checked; the sample behind ``read_tach()`` / ``read_drive_torque()``, the
velocity re-quantized to the tach word), EMCY, the drive's heartbeat, malformed and unexpected
frames, and the supervision built on them (latched faults, the first kept in ``fault``):
``heartbeat_lost``, ``tpdo_timeout``, ``emcy:0xXXXX`` (any EMCY but error reset and the
``can.emcy_informational`` codes, which are counted as ``emcy_info``),
``drive_fault`` (statusword FAULT / FAULT REACTION ACTIVE), ``drive_disabled`` (the drive left
OPERATION ENABLED by itself), ``drive_reset`` / ``drive_not_operational`` (heartbeat state),
``malformed_frames`` / ``unexpected_frames`` (``malformed_limit`` / ``unexpected_limit`` within
one second of mission time; single bad frames are only counted). The live driver
(``drivers.canopen_wheel.CanopenWheel``) is one; so is the decoder below, so a replayed log is
judged by the very code that judged the live bus.

``CanFrameDecoder`` reads a bus it is not part of (a replayed raw CAN log): ``feed(msg)`` takes
one ``can.Message``, the frame's own timestamp as mission time (the sender keeps the logged
times: python-can ``virtual`` with ``preserve_timestamps=True``), and never raises. The master's
traffic is read, not counted as unexpected: a SYNC starts a drive cycle (the supervision of the
live cycle runs there, the TPDO1 that follows is stamped with the SYNC's time), an RPDO1 gives the
target torque that was on the wire (``last_target``; a controlword other than ENABLE OPERATION
ends the cycling, as the master's ``stop()`` or fault reaction does), NMT, SDO requests and
responses and the master's heartbeat are counted in ``listen_counters``. ``on_sample(tach,
torque)`` and ``on_target(t_s, controlword, torque_nm)`` (optional) see every decoded TPDO1 and
RPDO1. It has no bus and no way to send.

``ListenOnlyCanWheel`` is that decoder on a bus: ``start()`` opens the bus of ``params`` (or
takes one) behind a ``ReceiveOnlyBus``, whose ``send`` raises, and a notifier thread feeds every
frame; ``frames_seen`` / ``wait_frames(n)`` tell when the frames sent so far were handled.
``write_command`` keeps the flight code's command (nothing goes out).

The frame layouts and scaling are ``drivers.cia402``'s, shared with the driver and the
simulated drive.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError
from rwdither.fsw.clock import Clock
from rwdither.fsw.interfaces import SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

if TYPE_CHECKING:
    from rwdither.drivers.canopen_wheel import CanBusParams

log = logging.getLogger(__name__)

#: The counters ``DriveReceiver`` keeps (a driver adds its own).
RECEIVE_COUNTERS = ("tpdo_rx", "tpdo_timeouts", "emcy", "emcy_info", "malformed", "unexpected", "heartbeat_lost",
                    "heartbeat_rx", "error_frames", "reenabled_unseen")

#: a demand of at least this many per mille that the drive reports as exactly 0 torque actual
REENABLE_MIN_PERMILLE = 3


def open_can_bus(params: CanBusParams) -> can.BusABC:
    """The python-can bus of a ``can`` section (a ``virtual`` bus does not receive its own
    frames; other interfaces get the bit rate). DriverError naming the bus if it does not open."""
    kw: dict[str, Any] = {"interface": params.interface, "channel": params.channel}
    if params.interface == "virtual":
        kw["receive_own_messages"] = False
    else:
        kw["bitrate"] = params.bitrate
    try:
        return can.Bus(**kw)
    except Exception as e:
        raise DriverError(f"cannot open CAN {params.interface}:{params.channel}: {e}") from e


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


class DriveReceiver:
    """One CiA 402 drive as its master sees it: decoded frames and supervision (module docstring).

    ``params``: the ``can`` section (``CanBusParams``: node ids, velocity unit and scale,
    timeouts). ``clock``: read by ``read_tach`` / ``read_drive_torque`` for the age of the
    sample (None: the latest frame's time). Mission time (``_t_now_s``) and the time of the SYNC
    a TPDO1 answers (``_sync_t_s``) are set by the subclass: the live driver's cycle or the
    logged frames.
    """

    #: Appended to the log line of a latched fault: what the owner does about it.
    _fault_action = ""

    def __init__(self, params: CanBusParams, tach_format: TachFormat, clock: Clock | None = None, *,
                 malformed_limit: int = 5, unexpected_limit: int = 50,
                 counter_names: tuple[str, ...] = RECEIVE_COUNTERS) -> None:
        missing = set(RECEIVE_COUNTERS) - set(counter_names)
        if missing:
            raise ValueError(f"counter_names lacks {', '.join(sorted(missing))}")
        self.params = params
        self.tach_format = tach_format
        self.clock = clock
        self.counters: dict[str, int] = {k: 0 for k in counter_names}
        self.fault_history: list[tuple[float, str]] = []
        #: EMCY error code -> how many were received (error resets included).
        self.emcy_counts: dict[int, int] = {}
        self._malformed = _Density(malformed_limit)
        self._unexpected = _Density(unexpected_limit)
        self._lock = threading.RLock()
        self._tpdo_cond = threading.Condition(self._lock)
        self._shared_cobs: frozenset[int] = frozenset()   # other nodes' COB-IDs on this bus
        self._reset_receiver()

    def share_cob_ids(self, cob_ids: Any) -> None:
        """Another node shares this bus (a CiA 404 torque sensor, ``drivers.cia404_sensor``): frames
        on its ``cob_ids`` belong to that node's driver, so the drive's receiver neither reads nor
        counts them as unexpected (a sensor's 100 TPDOs a second would otherwise fault it)."""
        self._shared_cobs = self._shared_cobs | frozenset(int(c) for c in cob_ids)

    def _reset_receiver(self) -> None:
        self._cycling = False                # the master cycles the drive: state changes are faults
        self._fault: str | None = None
        self._t_now_s: float | None = None
        self._sync_t_s = 0.0
        self._sample: tuple[float, int, int, int, int] | None = None   # t_s, sw, vel, tq, seq
        # RPDO1 demands (controlword, per mille) of the last two cycles: the TPDO at SYNC k reports
        # the torque over the period the demand of cycle k-1 acted in
        # the RPDO1 demands of the last three cycles, oldest first
        self._demands: tuple[tuple[int, int] | None, ...] = (None, None, None)
        self._last_tpdo_state: C.State | None = None
        self._tpdo_count = 0
        self._tpdo_t_s = 0.0
        self._tpdo_stale = False
        self._hb_rx_t_s = 0.0
        self._hb_stale = False
        self.rated_torque_nm = self.params.rated_torque_nm

    # ----------------------------------------------------------------------------------------
    # read-out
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

    def _now_s(self) -> float:
        t = self._t_now_s or 0.0
        return t if self.clock is None else max(t, self.clock.now_s())

    def read_tach(self) -> TachSample:
        """The latest TPDO1 as a tach sample: velocity actual re-quantized to the tach word,
        stamped with its SYNC's time; TIMEOUT when older than ``tpdo_timeout_s`` (or none yet),
        ERROR when the statusword shows FAULT / FAULT REACTION ACTIVE."""
        with self._lock:
            s = self._sample
            now = self._now_s()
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
            now = self._now_s()
        if s is None:
            return None
        t_s, _sw, _vel, tq, seq = s
        status = SampleStatus.TIMEOUT if now - t_s > self.params.tpdo_timeout_s + 1e-9 else SampleStatus.OK
        return TorqueSample(t_s, C.permille_to_torque_nm(tq, self.rated_torque_nm), seq, status)

    # ----------------------------------------------------------------------------------------
    # supervision
    # ----------------------------------------------------------------------------------------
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

    def _set_fault(self, reason: str) -> bool:
        """Record a fault; -> True when it is the one latched now (the first)."""
        t = self._t_now_s if self._t_now_s is not None else 0.0
        if self._fault is not None and any(r == reason for _, r in self.fault_history):
            return False                 # a condition that persists is reported once
        self.fault_history.append((t, reason))
        del self.fault_history[:-20]
        if self._fault is None:
            self._fault = reason
            log.error("CAN wheel fault at t=%.3f s: %s%s", t, reason, self._fault_action)
            return True
        log.info("CAN wheel: further fault %s (latched: %s)", reason, self._fault)
        return False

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

    # ----------------------------------------------------------------------------------------
    # the drive's frames
    # ----------------------------------------------------------------------------------------
    def _on_drive_frame(self, msg: can.Message) -> bool:
        """Error frames, extended / remote frames and the drive's TPDO1, EMCY and heartbeat:
        handled here (True); any other frame is the caller's (False)."""
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            return True
        if msg.is_extended_id or msg.is_remote_frame:
            self._count_unexpected(msg)
            return True
        nid = self.params.node_id
        cob = msg.arbitration_id
        if cob == C.COB_TPDO1 + nid:
            self._on_tpdo(bytes(msg.data))
        elif cob == C.COB_EMCY + nid:
            self._on_emcy(msg)
        elif cob == C.COB_HEARTBEAT + nid:
            self._on_heartbeat(msg)
        else:
            return False
        return True

    def _on_tpdo(self, data: bytes) -> None:
        try:
            sw, vel, tq = C.decode_tpdo1(data)
        except ValueError:
            self._count_malformed("TPDO1", data)
            return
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
                else:
                    self._check_reenabled(state, tq)
            self._last_tpdo_state = state
            self._tpdo_cond.notify_all()

    def _note_demand(self, cw: int, pm: int) -> None:
        """The RPDO1 (controlword, torque per mille) of this cycle (the master's, or one seen on the bus)."""
        self._demands = (self._demands[1], self._demands[2], (cw, pm))

    def _check_reenabled(self, state: C.State, tq_actual_pm: int) -> None:
        """A drive that left OPERATION ENABLED between two SYNCs is put back by the next cyclic
        controlword (ENABLE OPERATION from SWITCHED ON) before its TPDO: the statusword never shows it.
        What does show is the torque: the power stage was off, so the torque actual over a period
        whose demand was at least REENABLE_MIN_PERMILLE is exactly 0. Counted (``reenabled_unseen``)
        and logged; the drive runs on (the flight code is not faulted for it).

        Only under a demand held over two periods (the one the TPDO reports and the one before it):
        in real time a TPDO that arrives after the next SYNC went out reports the period before the
        one it is set against, and at a step from zero demand its zero torque is no anomaly."""
        before, prev = self._demands[0], self._demands[1]
        if (state == C.State.OPERATION_ENABLED and self._last_tpdo_state == C.State.OPERATION_ENABLED
                and prev is not None and prev[0] == C.CW_ENABLE_OPERATION
                and abs(prev[1]) >= REENABLE_MIN_PERMILLE and tq_actual_pm == 0
                and before is not None and before[0] == C.CW_ENABLE_OPERATION
                and abs(before[1]) >= REENABLE_MIN_PERMILLE and (before[1] > 0) == (prev[1] > 0)):
            n = self.counters.get("reenabled_unseen", 0) + 1
            self.counters["reenabled_unseen"] = n
            if n & (n - 1) == 0:                # 1, 2, 4, 8, ...: throttled
                log.warning("drive %d left OPERATION ENABLED between SYNCs (0 torque actual for a %d per "
                            "mille demand) and was re-enabled by the cyclic controlword (reenabled_unseen #%d)",
                            self.params.node_id, prev[1], n)

    def _on_emcy(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        try:
            code, register, _extra = C.decode_emcy(data)
        except ValueError:
            self._count_malformed("EMCY", data)
            return
        with self._lock:
            self.counters["emcy"] += 1
            self.emcy_counts[code] = self.emcy_counts.get(code, 0) + 1
            self._classify_emcy(code, register)
        self._emcy_received(msg, data)

    def _classify_emcy(self, code: int, register: int) -> None:
        """EMCY by class (under the lock): error reset logged; the ``can.emcy_informational`` codes
        counted as ``emcy_info`` and logged; any other a latched fault."""
        if C.is_error_reset(code):
            log.info("EMCY error reset from node %d", self.params.node_id)
        elif C.emcy_matches(code, self._emcy_informational()):
            self.counters["emcy_info"] += 1
            log.warning("EMCY 0x%04X (%s), error register 0x%02X: informational (can.emcy_informational)",
                        code, C.emcy_name(code), register)
        else:
            log.warning("EMCY 0x%04X (%s), error register 0x%02X", code, C.emcy_name(code), register)
            self._set_fault(C.fault_reason_for_emcy(code))

    def _emcy_informational(self) -> Any:
        """The EMCY codes that are informational (``can.emcy_informational``), parsed once."""
        pats = getattr(self, "_emcy_info_parsed", None)
        if pats is None:
            pats = self._emcy_info_parsed = C.parse_emcy_patterns(getattr(self.params, "emcy_informational", ""))
        return pats

    def _on_heartbeat(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        try:
            state = C.decode_heartbeat(data)
        except ValueError:
            self._count_malformed("heartbeat", data)
            return
        with self._lock:
            self.counters["heartbeat_rx"] += 1
            self._hb_rx_t_s = self._t_now_s if self._t_now_s is not None else 0.0
            self._hb_stale = False
            if self._cycling and state != C.NMT_OPERATIONAL:
                self._set_fault("drive_reset" if state == C.NMT_BOOTUP else "drive_not_operational")
        self._heartbeat_received(msg, data)

    def _emcy_received(self, msg: can.Message, data: bytes) -> None:
        """A valid EMCY, after it was handled (for a consumer that wants it too)."""

    def _heartbeat_received(self, msg: can.Message, data: bytes) -> None:
        """A valid heartbeat of the drive, after it was handled."""


class CanFrameDecoder(DriveReceiver):
    """Decodes the CAN traffic between a CiA 402 master and its drive, frame by frame, without a bus.

    ``feed(msg)``: one frame (module docstring). ``params.rated_torque_nm`` must be set: the
    drive's 0x6076 is on no frame. ``listen_counters``: the master's frames (``sync``, ``rpdo``,
    ``nmt``, ``sdo_rx``, ``master_heartbeat``) and the drive's SDO responses (``sdo_tx``).
    """

    _fault_action = " (decoded)"

    def __init__(self, params: CanBusParams, tach_format: TachFormat, clock: Clock | None = None, *,
                 malformed_limit: int = 5, unexpected_limit: int = 50,
                 counter_names: tuple[str, ...] = RECEIVE_COUNTERS) -> None:
        if not (params.rated_torque_nm > 0 and math.isfinite(params.rated_torque_nm)):
            raise DriverError("listen-only CAN decoding: can.rated_torque_nm must be set (the drive's "
                              "rated torque 0x6076 is read by the master's SDO boot, not from the bus)")
        super().__init__(params, tach_format, clock, malformed_limit=malformed_limit,
                         unexpected_limit=unexpected_limit, counter_names=counter_names)
        self.listen_counters: dict[str, int] = {k: 0 for k in (
            "sync", "rpdo", "nmt", "sdo_rx", "sdo_tx", "master_heartbeat", "other_nodes")}
        self.last_target: tuple[float, int, float] | None = None      # t_s, controlword, torque_nm
        self.on_sample: Callable[[TachSample, TorqueSample | None], None] | None = None
        self.on_target: Callable[[float, int, float], None] | None = None
        self._sync_seen = False

    def feed(self, msg: can.Message) -> None:
        """Decode one frame (its timestamp is mission time). Never raises: a frame whose handling
        fails is counted as malformed."""
        try:
            n = self._tpdo_count
            self._feed(msg)
            cb = self.on_sample
            if cb is not None and self._tpdo_count != n:
                cb(self.read_tach(), self.read_drive_torque())
        except Exception:
            self.counters["malformed"] += 1
            log.exception("frame handling failed")

    def _feed(self, msg: can.Message) -> None:
        t = float(msg.timestamp)
        with self._lock:
            self._t_now_s = t
        if msg.arbitration_id in self._shared_cobs and not (msg.is_extended_id or msg.is_error_frame):
            self.listen_counters["other_nodes"] += 1
            return
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame or not self._on_master_frame(msg, t):
            if not self._on_drive_frame(msg):
                self._count_unexpected(msg)

    def _on_master_frame(self, msg: can.Message, t: float) -> bool:
        """The master's SYNC, RPDO1, NMT, SDO and heartbeat (and the drive's SDO responses): True."""
        p = self.params
        nid = p.node_id
        cob = msg.arbitration_id
        data = bytes(msg.data)
        lc = self.listen_counters
        if cob == C.COB_SYNC:
            with self._lock:
                lc["sync"] += 1
                if not self._sync_seen:
                    # the first SYNC is the first drive cycle: supervision starts
                    self._sync_seen = True
                    self._hb_rx_t_s = self._tpdo_t_s = t
                    self._cycling = True
                self._supervise(t)
                self._sync_t_s = t
        elif cob == C.COB_RPDO1 + nid:
            try:
                cw, pm = C.decode_rpdo1(data)
            except ValueError:
                self._count_malformed("RPDO1", data)
                return True
            torque = C.permille_to_torque_nm(pm, self.rated_torque_nm)
            with self._lock:
                lc["rpdo"] += 1
                self.last_target = (t, cw, torque)
                self._note_demand(cw, pm)
                if cw != C.CW_ENABLE_OPERATION:
                    self._cycling = False       # the master disables the drive: stop() or fault reaction
            cb = self.on_target
            if cb is not None:
                cb(t, cw, torque)
        elif cob == C.COB_NMT:
            with self._lock:
                lc["nmt"] += 1
        elif cob == C.COB_SDO_RX + nid:
            with self._lock:
                lc["sdo_rx"] += 1
        elif cob == C.COB_SDO_TX + nid:
            with self._lock:
                lc["sdo_tx"] += 1
        elif cob == C.COB_HEARTBEAT + p.master_node_id:
            try:
                C.decode_heartbeat(data)
            except ValueError:
                self._count_malformed("master heartbeat", data)
                return True
            with self._lock:
                lc["master_heartbeat"] += 1
        else:
            return False
        return True


class ReceiveOnlyBus(can.BusABC):
    """A python-can bus that receives from ``bus`` and cannot send: ``send`` and
    ``send_periodic`` raise ``can.CanOperationError``. ``shutdown()`` shuts ``bus`` down only if
    ``own`` (the bus was opened for this wrapper)."""

    def __init__(self, bus: can.BusABC, own: bool = False) -> None:
        self._rx = bus
        self._own = own
        self.channel_info = f"receive-only {getattr(bus, 'channel_info', '')}".strip()
        channel: Any = getattr(bus, "channel", None)
        super().__init__(channel=channel)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._rx.recv(timeout), True          # the wrapped bus applied its own filters

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("receive-only bus: a listen-only decoder never transmits")

    def send_periodic(self, *args: Any, **kwargs: Any) -> Any:
        raise can.CanOperationError("receive-only bus: a listen-only decoder never transmits")

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        if self._own:
            self._rx.shutdown()


class ListenOnlyCanWheel(CanFrameDecoder):
    """``CanFrameDecoder`` on a bus: the CAN wheel of a replayed raw CAN log (module docstring).

    ``params``: the ``can`` section of the run that made the log (node ids, velocity unit and
    scale, rated torque, timeouts; ``interface`` / ``channel`` / ``bitrate`` say which bus to
    open). ``clock``: mission time for the age of the samples (``SimClock`` on the logged
    timeline). ``bus``: receive from this bus instead of opening one (not shut down by
    ``stop()``). The bus is only ever held behind a ``ReceiveOnlyBus``.
    """

    def __init__(self, params: CanBusParams, tach_format: TachFormat, clock: Clock, bus: can.BusABC | None = None,
                 *, malformed_limit: int = 5, unexpected_limit: int = 50) -> None:
        super().__init__(params, tach_format, clock, malformed_limit=malformed_limit,
                         unexpected_limit=unexpected_limit, counter_names=RECEIVE_COUNTERS + ("commands",))
        self._given = None if bus is None else ReceiveOnlyBus(bus)     # no sending handle is kept
        self.bus: ReceiveOnlyBus | None = None
        self.command: WheelCommand | None = None
        self.frames_seen = 0
        self._frames_cond = threading.Condition()
        self._notifier: can.Notifier | None = None

    def start(self) -> None:
        """Open the bus (receive only) and decode every frame from now on. DriverError if the bus
        does not open."""
        if self.bus is not None:
            return
        given = self._given
        if given is not None and given._is_shutdown:       # started again after stop()
            given = self._given = ReceiveOnlyBus(given._rx)
        self.bus = given if given is not None else ReceiveOnlyBus(open_can_bus(self.params), own=True)
        with self._frames_cond:
            self.frames_seen = 0
        self._notifier = can.Notifier(self.bus, [self._on_message], timeout=0.01)

    def stop(self) -> None:
        """Stop decoding and close the bus (idempotent; never raises)."""
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(2.0)
        bus, self.bus = self.bus, None
        if bus is not None:                 # a bus given to the wheel stays open (ReceiveOnlyBus)
            try:
                bus.shutdown()
            except Exception as e:       # closing a dead adapter
                log.debug("bus shutdown: %s", e)

    def _on_message(self, msg: can.Message) -> None:
        try:
            self.feed(msg)
        finally:
            with self._frames_cond:
                self.frames_seen += 1
                self._frames_cond.notify_all()

    def wait_frames(self, n: int, timeout_s: float = 5.0) -> bool:
        """Wait (wall time) until ``n`` frames were handled; -> whether they were."""
        deadline = time.monotonic() + timeout_s
        with self._frames_cond:
            while self.frames_seen < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._frames_cond.wait(left)
        return True

    def write_command(self, cmd: WheelCommand) -> None:
        """Keep the command (``command``); nothing is sent."""
        with self._lock:
            self.command = cmd
            self.counters["commands"] += 1
