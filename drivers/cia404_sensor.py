"""Reaction-torque sensor as a CANopen measuring device (CiA 404) on the wheel drive's bus.

``Cia404TorqueSensor`` is a ``fsw.interfaces.TorqueSensor`` with the surface of
``drivers.serial_sensor.SerialTorqueSensor`` (``start``, ``stop``, ``poll``, ``read_torque``,
``fault``, ``silent``, ``last_sample``, ``counters``; threaded or lockstep). It is a second node
on the bus of a ``drivers.canopen_wheel.CanopenWheel`` and uses that wheel's canopen ``Network``
(``CanopenWheel.network``): one bus, one SYNC (the wheel's), both nodes answer it.

Objects used (CiA 404, analogue input function block; channel = sub-index ``channel``):

* 0x1000 device type: the low 16 bits must be 404 (0x0194), else the boot stops.
* process value, one of (``pv_object``):
  0x6130 AI input PV, REAL32, in the physical unit of 0x6131;
  0x7130 AI input PV, INTEGER16, and 0x9130 AI input PV, INTEGER32, both with 0x6132 decimal
  digits (raw 123456 with 3 digits is 123.456 units).
* 0x6131 AI physical unit PV, UNSIGNED32 in the CiA 303-2 layout: byte 3 the decimal prefix
  (a signed power of ten: 0xFD = milli), byte 2 the SI unit code. The prefix scales the PV; the
  unit code is logged (``unit_code``), not checked.
* 0x6132 AI decimal digits PV, UNSIGNED8 (integer PV objects only).
* 0x6150 AI status, UNSIGNED8 (bit 0 PV not valid, bit 1 positive overload, bit 2 negative
  overload), mapped behind the PV when ``status`` is on: a sample with a bit set is
  ``SampleStatus.ERROR``.
* 0x1017 heartbeat producer time (written), 0x1800 / 0x1A00 TPDO1 communication and mapping
  (written: the PV [and the status], transmission type 1 = every SYNC; a device whose mapping is
  read-only keeps its own, which must then equal the one asked for).

The torque is ``torque_nm = scale * PV_raw - offset_nm`` with ``scale`` from the device
(``10 ** (prefix - decimal_digits)`` N-m per raw count: the PV is taken to be in N-m with the
0x6131 prefix) unless ``torque_sensor.scale`` overrides it (non-zero).

Supervision: no TPDO for ``stale_cycles`` SYNC cycles in a row -> ``silent`` (not latched: it
ends when TPDOs come back); no heartbeat for ``heartbeat_timeout_s`` -> ``heartbeat_lost``; once
the node was OPERATIONAL, a heartbeat in another state -> ``not_operational`` (boot-up:
``sensor_reset``); an EMCY other than error
reset -> ``emcy:0xXXXX``; more than ``malformed_limit`` malformed frames within one second ->
``malformed_frames`` (these latched: the first one is kept). Malformed frames (wrong length, bad
heartbeat byte) and unexpected ones (the node's other PDO COB-IDs) are counted, never raised.
While ``fault`` is set ``read_torque`` returns None. The bench turns a sensor fault that lasts
``BenchPhase.SENSOR_SILENT_CYCLES`` control cycles into ``torque_sensor_silent``: the flight code
goes to SAFE and the wheel gets zero torque. A silent sensor is therefore seen by the driver at
the ``stale_cycles``-th SYNC without a TPDO and ends in zero torque at most
``SENSOR_SILENT_CYCLES`` control cycles later.

The driver is a ``drivers.base.PeriodicDevice`` at the SYNC rate: ``_open`` boots the node,
``_cycle`` is one poll, ``_close`` puts the node back to PRE-OPERATIONAL. Lockstep
(``threaded=False``): the caller runs one ``poll()`` (= ``cycle_once(clock.now_s())``) per wheel
cycle, after ``CanopenWheel.cycle_once``; ``poll`` waits (at most ``lockstep_wait_s`` of wall time; after an
unanswered cycle 0.25 s, after three none) for the TPDO answering that cycle's SYNC. Threaded:
TPDOs arrive on the CAN notifier and the own thread's cycle supervises (silence, heartbeat) at
the SYNC rate without waiting. Samples are stamped on arrival with the injected clock.

``decode_pdo`` / ``PdoDecoder`` are the frame decoding alone (pure, fast), shared with the tests.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError, PeriodicDevice
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, build_table, choice, flag, integer, num
from rwdither.fsw.interfaces import SampleStatus, TorqueSample

log = logging.getLogger(__name__)

DEVICE_PROFILE_CIA404 = 404
AI_INPUT_PV_REAL32 = 0x6130
AI_INPUT_PV_INT16 = 0x7130
AI_INPUT_PV_INT32 = 0x9130
AI_PHYSICAL_UNIT_PV = 0x6131
AI_DECIMAL_DIGITS_PV = 0x6132
AI_STATUS = 0x6150
AI_STATUS_NOT_VALID = 0x01
AI_STATUS_POSITIVE_OVERLOAD = 0x02
AI_STATUS_NEGATIVE_OVERLOAD = 0x04
TPDO1_COMMUNICATION = 0x1800
TPDO1_MAPPING = 0x1A00
PDO_COB_INVALID = 0x80000000
#: process value objects: index -> (struct format, bytes, integer with decimal digits)
PV_OBJECTS: dict[int, tuple[str, int, bool]] = {
    AI_INPUT_PV_REAL32: ("<f", 4, False),
    AI_INPUT_PV_INT16: ("<h", 2, True),
    AI_INPUT_PV_INT32: ("<i", 4, True),
}
SEQ_MODULUS = 1 << 16


@dataclass(frozen=True)
class Cia404SensorParams:
    """CiA 404 reaction-torque sensor (config section ``torque_sensor`` with ``kind: cia404``)."""

    kind: str = choice("cia404", doc="sensor kind", default="cia404")
    node_id: int = integer(ge=1, le=127, doc="the sensor's node id (not the drive's)", default=6)
    pv_object: int = integer(ge=0, le=0xFFFF, doc="process value: 0x6130 (REAL32), 0x7130 "
                                                  "(INTEGER16) or 0x9130 (INTEGER32)",
                              default=AI_INPUT_PV_INT32)
    channel: int = integer(ge=1, le=254, doc="analogue input channel = sub-index", default=1)
    status: bool = flag(doc="map AI status 0x6150 behind the PV (overload -> sample error)", default=True)
    scale: float = num(doc="N-m per raw PV count; 0 = from 0x6131 prefix and 0x6132 digits", default=0.0)
    offset_nm: float = num(doc="zero-torque reading (N-m, after scaling), subtracted", default=0.0)
    heartbeat_period_s: float = num(ge=0.01, le=10, doc="sensor heartbeat producer time 0x1017", default=0.1)
    heartbeat_timeout_s: float = num(gt=0, le=60, doc="no heartbeat for this long -> fault", default=0.35)
    stale_cycles: int = integer(ge=1, le=1000, doc="SYNC cycles without a TPDO -> silent", default=3)

    def validate(self, path: str) -> None:
        if self.pv_object not in PV_OBJECTS:
            raise ConfigError(f"{path}.pv_object: must be one of "
                              f"{', '.join(f'0x{k:04X}' for k in PV_OBJECTS)}, got 0x{self.pv_object:04X}")
        if not math.isfinite(self.scale):
            raise ConfigError(f"{path}.scale: must be finite")
        if self.heartbeat_timeout_s <= self.heartbeat_period_s:
            raise ConfigError(f"{path}.heartbeat_timeout_s: must be > heartbeat_period_s "
                              f"({self.heartbeat_period_s:g}), got {self.heartbeat_timeout_s:g}")


def load_params(data: Mapping[str, Any], path: str = "torque_sensor") -> Cia404SensorParams:
    """Validate a ``torque_sensor`` mapping of kind cia404; absent keys take their fields' defaults."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: must be a mapping, got {type(data).__name__}")
    return build_table(Cia404SensorParams, data, path)


# ------------------------------------------------------------------------------------------------
# frame decoding (pure)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PdoLayout:
    """The TPDO as mapped: the PV object, then (``status``) one status byte."""

    pv_object: int = AI_INPUT_PV_INT32
    status: bool = True

    @property
    def pv_bytes(self) -> int:
        return PV_OBJECTS[self.pv_object][1]

    @property
    def length(self) -> int:
        return self.pv_bytes + (1 if self.status else 0)

    def mapping(self, channel: int) -> list[int]:
        """The 0x1A00 entries: (index << 16) | (sub << 8) | bits."""
        out = [(self.pv_object << 16) | (channel << 8) | (8 * self.pv_bytes)]
        if self.status:
            out.append((AI_STATUS << 16) | (channel << 8) | 8)
        return out


class PdoError(DriverError):
    """A TPDO that cannot be a sample; ``reason`` is the counter it goes to."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


def decode_pdo(data: bytes, layout: PdoLayout) -> tuple[float, int]:
    """One TPDO's data -> (raw PV as a number, status byte; 0 when unmapped).

    ``PdoError`` (reason ``bad_length`` or ``non_finite``) when it is not a sample."""
    if len(data) != layout.length:
        raise PdoError("bad_length", f"TPDO of {len(data)} bytes, mapped {layout.length}")
    fmt, n, _ = PV_OBJECTS[layout.pv_object]
    raw, = struct.unpack_from(fmt, data, 0)
    if not math.isfinite(raw):
        raise PdoError("non_finite", f"PV {raw!r}")
    status = data[n] if layout.status else 0
    return float(raw), status


def encode_pdo(raw: float, status: int, layout: PdoLayout) -> bytes:
    """The TPDO a device sends for ``raw`` (a count for integer objects) and ``status``."""
    fmt = PV_OBJECTS[layout.pv_object][0]
    body = struct.pack(fmt, raw if fmt == "<f" else int(raw))
    return body + (bytes([status & 0xFF]) if layout.status else b"")


class PdoDecoder:
    """``decode_pdo`` with counting: ``feed(data)`` -> (torque N-m, SampleStatus) or None; every
    input is counted once: ``frames`` (a sample, possibly with status error) or one error counter."""

    COUNTERS = ("frames", "bad_length", "non_finite", "status_errors")

    def __init__(self, layout: PdoLayout, scale: float, offset_nm: float = 0.0) -> None:
        self.layout = layout
        self.scale = float(scale)
        self.offset_nm = float(offset_nm)
        self.counters: dict[str, int] = {k: 0 for k in self.COUNTERS}

    def feed(self, data: bytes) -> tuple[float, SampleStatus, int] | None:
        try:
            raw, status = decode_pdo(bytes(data), self.layout)
        except PdoError as e:
            self.counters[e.reason] += 1
            return None
        torque = self.scale * raw - self.offset_nm
        if not math.isfinite(torque):          # a REAL32 PV times a large scale
            self.counters["non_finite"] += 1
            return None
        self.counters["frames"] += 1
        if status:
            self.counters["status_errors"] += 1
            return torque, SampleStatus.ERROR, status
        return torque, SampleStatus.OK, 0


def unit_prefix(unit: int) -> tuple[int, int]:
    """0x6131 (CiA 303-2 layout) -> (power of ten of the prefix, SI unit code)."""
    prefix = (unit >> 24) & 0xFF
    return (prefix - 256 if prefix >= 128 else prefix), (unit >> 16) & 0xFF


# ------------------------------------------------------------------------------------------------
# a wheel sharing its bus
# ------------------------------------------------------------------------------------------------
# ------------------------------------------------------------------------------------------------
# the driver
# ------------------------------------------------------------------------------------------------
COUNTER_NAMES = PdoDecoder.COUNTERS + (
    "malformed",        # frames of the node that cannot be what their COB-ID says (TPDO errors included)
    "unexpected",       # frames on the node's other PDO COB-IDs
    "heartbeat_rx", "emcy", "sdo_errors",
    "timeouts",         # transitions into silent (one per outage)
    "overwritten",      # samples replaced by a newer one before read_torque collected them
    "gaps",             # TPDOs missed between two polls (lockstep: cycles with none)
    "polls",
)
_MISSED_BEFORE_NO_WAIT = 3
_MISSED_WAIT_S = 0.25


class Cia404TorqueSensor(PeriodicDevice):
    """The CiA 404 sensor node's driver on the ``wheel``'s bus (see the module docstring).

    ``wheel``: the ``CanopenWheel`` whose ``network`` and SYNC this sensor shares; started
    before this sensor (``Rig.start`` does). ``clock``: mission time (``now_s()``).
    ``cycle_hz``: the SYNC rate (default the wheel's ``params.cycle_hz``).
    """

    device_name = "cia404-sensor"

    def __init__(self, params: Cia404SensorParams, wheel: Any, clock: Clock, threaded: bool = True, *,
                 cycle_hz: float | None = None, lockstep_wait_s: float = 2.0, malformed_limit: int = 5,
                 sdo_timeout_s: float = 0.3, lockstep: bool | None = None) -> None:
        self.params = params
        self.wheel = wheel
        self.cycle_hz = float(cycle_hz if cycle_hz is not None else wheel.params.cycle_hz)
        self.counters: dict[str, int] = {k: 0 for k in COUNTER_NAMES}
        super().__init__(clock, 1.0 / self.cycle_hz, threaded=threaded)
        self.lockstep_wait_s = float(lockstep_wait_s)
        # lockstep (the default without a thread): a cycle's poll waits for its TPDO up to
        # lockstep_wait_s; unthreaded in real time (the bench's tick thread): at most half a period
        self.lockstep = (not self.threaded) if lockstep is None else bool(lockstep)
        self.malformed_limit = int(malformed_limit)
        self.sdo_timeout_s = float(sdo_timeout_s)
        self.layout = PdoLayout(params.pv_object, params.status)
        self.decoder: PdoDecoder | None = None
        self.scale_nm_per_count: float | None = None
        self.unit_code: int | None = None
        self.decimal_digits: int | None = None
        self.prefix_exp: int | None = None
        nid = params.node_id
        self.cob_tpdo = C.COB_TPDO1 + nid
        self.cob_heartbeat = C.COB_HEARTBEAT + nid
        self.cob_emcy = C.COB_EMCY + nid
        self.cob_sdo_tx = C.COB_SDO_TX + nid
        self.cob_other_pdos = tuple(base + nid for base in (0x280, 0x380, 0x480))
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._net: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._subs: list[tuple[int, Callable]] = []
        self._reset()

    def _reset(self) -> None:
        self._running = False
        self._latest: TorqueSample | None = None
        self._last: TorqueSample | None = None
        self._rx = 0                        # TPDOs accepted (any status)
        self._rx_polled = 0
        self._missed_in_row = 0
        self._last_poll_s: float | None = None
        self._last_rx_s: float | None = None
        self._last_hb_s: float | None = None
        self._started_s: float | None = None
        self._fault: str | None = None
        self._silent_latched = False
        self._malformed_t: deque[float] = deque()
        self._seen_operational = False
        self._new_samples = 0
        self.last_status = 0

    # ---------------------------------------------------------------- lifecycle
    def _open(self) -> None:
        """``start()``: boot the node over SDO (checks, scaling, TPDO, heartbeat), start it; raises
        DriverError."""
        net = getattr(self.wheel, "network", None)
        if net is None:
            raise DriverError("CiA 404 sensor: the wheel's CAN network is not up (start the wheel first)")
        self._net = net
        nid = self.params.node_id
        if nid == getattr(getattr(self.wheel, "params", None), "node_id", None):
            raise DriverError(f"torque_sensor.node_id: {nid} is the drive's node id")
        share = getattr(self.wheel, "share_cob_ids", None)
        if share is not None:
            share((self.cob_tpdo, self.cob_heartbeat, self.cob_emcy, self.cob_sdo_tx) + self.cob_other_pdos)
        else:
            log.warning("CiA 404 sensor: the wheel driver does not share its bus; it will count the "
                        "sensor's frames as unexpected")
        node = canopen.RemoteNode(nid, canopen.ObjectDictionary())
        node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
        net.add_node(node)
        # heartbeat and EMCY are parsed here (length-checked), not by canopen's handlers
        for cob, cb in ((self.cob_heartbeat, node.nmt.on_heartbeat), (self.cob_emcy, node.emcy.on_emcy)):
            try:
                net.unsubscribe(cob, cb)
            except (KeyError, ValueError):
                pass
        self._node = node
        try:
            self._boot()
        except Exception as e:
            self._detach()
            if isinstance(e, DriverError):
                raise
            raise DriverError(f"CiA 404 sensor node {nid}: {e}") from e
        with self._lock:
            self._reset()
            self._running = True
            self._started_s = self._last_hb_s = self.clock.now_s()
        for cob, cb in ((self.cob_tpdo, self._on_tpdo), (self.cob_heartbeat, self._on_heartbeat),
                        (self.cob_emcy, self._on_emcy)) + tuple((c, self._on_other) for c in self.cob_other_pdos):
            net.subscribe(cob, cb)
            self._subs.append((cob, cb))
        self._send(C.COB_NMT, C.encode_nmt(C.NMT_START, nid))
        log.info("CiA 404 sensor: node %d operational, PV 0x%04X:%d, %.3g N-m per count", nid,
                 self.params.pv_object, self.params.channel, self.scale_nm_per_count)

    def _close(self) -> None:
        """``stop()``: put the node back to PRE-OPERATIONAL (if the bus is still up) and unsubscribe."""
        if self._net is None:
            return
        with self._cond:
            self._running = False
            self._cond.notify_all()
        if getattr(self._net, "bus", None) is not None:
            self._send(C.COB_NMT, C.encode_nmt(C.NMT_ENTER_PRE_OPERATIONAL, self.params.node_id))
        self._detach()

    def _detach(self) -> None:
        net, self._net = self._net, None
        if net is None:
            return
        for cob, cb in self._subs:
            try:
                net.unsubscribe(cob, cb)
            except (KeyError, ValueError):
                pass
        self._subs = []
        if self._node is not None:
            nid = self.params.node_id
            # RemoteNode.remove_network unsubscribes the handlers start() took off
            net.subscribe(self.cob_heartbeat, self._node.nmt.on_heartbeat)
            net.subscribe(self.cob_emcy, self._node.emcy.on_emcy)
            try:
                del net[nid]
            except (KeyError, ValueError):
                pass
            self._node = None

    # ---------------------------------------------------------------- boot
    def _up(self, index: int, sub: int, fmt: str) -> Any:
        assert self._node is not None
        try:
            data = self._node.sdo.upload(index, sub)
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as e:
            self.counters["sdo_errors"] += 1
            raise DriverError(f"CiA 404 sensor: SDO read 0x{index:04X}:{sub:02X} failed: {e}") from e
        n = struct.calcsize(fmt)
        if len(data) < n:
            self.counters["sdo_errors"] += 1
            raise DriverError(f"CiA 404 sensor: SDO read 0x{index:04X}:{sub:02X}: {len(data)} bytes, "
                              f"expected {n}")
        return struct.unpack_from(fmt, data)[0]

    def _down(self, index: int, sub: int, fmt: str, value: int, required: bool = True) -> bool:
        assert self._node is not None
        try:
            self._node.sdo.download(index, sub, struct.pack(fmt, value))
            return True
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as e:
            self.counters["sdo_errors"] += 1
            if required:
                raise DriverError(f"CiA 404 sensor: SDO write 0x{index:04X}:{sub:02X} failed: {e}") from e
            log.info("CiA 404 sensor: SDO write 0x%04X:%02X refused (%s)", index, sub, e)
            return False

    def _boot(self) -> None:
        p = self.params
        nid, ch = p.node_id, p.channel
        self._send(C.COB_NMT, C.encode_nmt(C.NMT_ENTER_PRE_OPERATIONAL, nid), must=True)
        dev = self._up(C.DEVICE_TYPE, 0, "<I")
        if dev & 0xFFFF != DEVICE_PROFILE_CIA404:
            raise DriverError(f"node {nid} is not a CiA 404 measuring device (device type 0x{dev:08X}); "
                              f"check torque_sensor.node_id")
        self.prefix_exp, self.unit_code = unit_prefix(self._up(AI_PHYSICAL_UNIT_PV, ch, "<I"))
        integer_pv = PV_OBJECTS[p.pv_object][2]
        self.decimal_digits = self._up(AI_DECIMAL_DIGITS_PV, ch, "<B") if integer_pv else 0
        self.scale_nm_per_count = (p.scale if p.scale != 0.0
                                   else 10.0 ** (self.prefix_exp - self.decimal_digits))
        self.decoder = PdoDecoder(self.layout, self.scale_nm_per_count, p.offset_nm)
        self._configure_tpdo()
        self._down(C.HEARTBEAT_PRODUCER, 0, "<H", int(round(p.heartbeat_period_s * 1000)))

    def _configure_tpdo(self) -> None:
        want = self.layout.mapping(self.params.channel)
        cob = self.cob_tpdo
        comm, mapping = TPDO1_COMMUNICATION, TPDO1_MAPPING
        disabled = self._down(comm, 1, "<I", cob | PDO_COB_INVALID, required=False)
        writable = disabled and self._down(mapping, 0, "<B", 0, required=False)
        if disabled and not writable:
            self._down(comm, 1, "<I", cob, required=False)     # a fixed mapping: the PDO back on
        if writable:
            for i, entry in enumerate(want, start=1):
                self._down(mapping, i, "<I", entry)
            self._down(mapping, 0, "<B", len(want))
            self._down(comm, 2, "<B", 1)                       # synchronous, every SYNC
            self._down(comm, 1, "<I", cob)
            return
        # a fixed mapping: it must be the one asked for
        n = self._up(mapping, 0, "<B")
        have = [self._up(mapping, i, "<I") for i in range(1, n + 1)]
        if have != want:
            raise DriverError("CiA 404 sensor: TPDO1 mapping is fixed to "
                              f"{', '.join(f'0x{e:08X}' for e in have)}; set torque_sensor.pv_object / "
                              "channel / status to match it")
        tt = self._up(comm, 2, "<B")
        if not 1 <= tt <= 240:
            raise DriverError(f"CiA 404 sensor: TPDO1 transmission type {tt} is not synchronous")

    def _send(self, cob_id: int, data: bytes, must: bool = False) -> bool:
        net = self._net
        try:
            if net is None:
                raise RuntimeError("not connected")
            net.send_message(cob_id, data)
            return True
        except (can.CanError, RuntimeError, OSError, ValueError) as e:
            if must:
                raise DriverError(f"CiA 404 sensor: CAN send 0x{cob_id:03X} failed: {e}") from e
            log.debug("CiA 404 sensor: send 0x%03X failed: %s", cob_id, e)
            return False

    # ---------------------------------------------------------------- HAL
    def read_torque(self) -> TorqueSample | None:
        """The newest sample since the previous call, else None (also while ``fault`` is set).
        In lockstep this first ``poll()``s. Never raises."""
        if not self.threaded and self._running:
            self.poll()
        now = self.clock.now_s()
        with self._lock:
            self._supervise(now)
            s, self._latest = self._latest, None
            return None if self._fault_now() else s

    def poll(self) -> int:
        """One cycle now (``cycle_once(clock.now_s())``) -> TPDOs accepted since the previous poll.
        Never raises."""
        if not self._running:
            return 0
        self._new_samples = 0
        self.cycle_once(self.clock.now_s())
        return self._new_samples

    def _cycle(self, t_s: float) -> None:
        """Lockstep: wait for this cycle's TPDO (bounded, see the module docstring), supervise;
        the TPDOs accepted since the previous cycle in ``_new_samples``. Threaded: supervise only."""
        now = self.clock.now_s()
        with self._cond:
            # lockstep: a cycle's first poll waits for its TPDO; more polls at the same time do not
            new_cycle = not self.threaded and now != self._last_poll_s
            self._last_poll_s = now
            self.counters["polls"] += 1
            if new_cycle and self._missed_in_row < _MISSED_BEFORE_NO_WAIT:
                bound = self.lockstep_wait_s if self._missed_in_row == 0 else min(_MISSED_WAIT_S,
                                                                                   self.lockstep_wait_s)
                if not self.lockstep:
                    bound = 0.5 / self.cycle_hz
                deadline = time.monotonic() + bound
                while self._rx == self._rx_polled and self._running:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
            n = self._rx - self._rx_polled
            self._rx_polled = self._rx
            if new_cycle:
                if n == 0:
                    self._missed_in_row += 1
                    self.counters["gaps"] += 1
                else:
                    self._missed_in_row = 0
            self._supervise(self.clock.now_s())
            self._new_samples = n

    # ---------------------------------------------------------------- status
    @property
    def silent(self) -> bool:
        """No TPDO for ``stale_cycles`` SYNC cycles (or not running)."""
        with self._lock:
            self._supervise(self.clock.now_s())
            return self._is_silent(self.clock.now_s())

    @property
    def fault(self) -> str | None:
        """None while healthy; the latched fault, else ``"silent"``."""
        with self._lock:
            self._supervise(self.clock.now_s())
            return self._fault_now()

    @property
    def last_sample(self) -> TorqueSample | None:
        return self._last

    def _fault_now(self) -> str | None:
        if self._fault is not None:
            return self._fault
        return "silent" if self._is_silent(self.clock.now_s()) else None

    def _is_silent(self, now_s: float) -> bool:
        if not self._running:
            return True
        ref = self._last_rx_s if self._last_rx_s is not None else self._started_s
        return ref is None or (now_s - ref) * self.cycle_hz >= self.params.stale_cycles - 1e-6

    def _supervise(self, now_s: float) -> None:          # under the lock
        if not self._running:
            return
        if self._is_silent(now_s):
            if not self._silent_latched:
                self._silent_latched = True
                self.counters["timeouts"] += 1
                log.warning("CiA 404 sensor: silent (no TPDO for %d cycles)", self.params.stale_cycles)
        else:
            self._silent_latched = False
        if self._last_hb_s is not None and now_s - self._last_hb_s > self.params.heartbeat_timeout_s + 1e-9:
            self._set_fault("heartbeat_lost")

    def _set_fault(self, reason: str) -> None:          # under the lock
        if self._fault is None:
            self._fault = reason
            log.warning("CiA 404 sensor node %d: fault %s", self.params.node_id, reason)

    # ---------------------------------------------------------------- reception (notifier thread)
    def _malformed(self, what: str, data: bytes) -> None:   # under the lock
        self.counters["malformed"] += 1
        n = self.counters["malformed"]
        if n & (n - 1) == 0:
            log.warning("CiA 404 sensor: malformed %s (%d bytes: %s; #%d)", what, len(data), data.hex(), n)
        now = self.clock.now_s()
        q = self._malformed_t
        q.append(now)
        while q and q[0] < now - 1.0:
            q.popleft()
        if len(q) > self.malformed_limit:
            self._set_fault("malformed_frames")

    def _on_tpdo(self, can_id: int, data: Any, timestamp: float) -> None:
        data = bytes(data)
        dec = self.decoder
        with self._cond:
            if not self._running or dec is None:
                return
            before = dict(dec.counters)
            out = dec.feed(data)
            for k, v in dec.counters.items():
                self.counters[k] = v
            if out is None:
                bad = next(k for k in dec.counters if dec.counters[k] != before[k])
                self._malformed(f"TPDO ({bad})", data)
                return
            torque, status, bits = out
            now = self.clock.now_s()
            self.last_status = bits
            self._rx += 1
            sample = TorqueSample(t_s=now, torque_nm=torque, seq=self._rx % SEQ_MODULUS, status=status)
            if self._latest is not None:
                self.counters["overwritten"] += 1
            self._latest = self._last = sample
            self._last_rx_s = now
            self._silent_latched = False
            self._cond.notify_all()

    def _on_heartbeat(self, can_id: int, data: Any, timestamp: float) -> None:
        data = bytes(data)
        with self._lock:
            if not self._running:
                return
            if len(data) != 1 or (data[0] & 0x7F) not in C.NMT_STATE_NAMES:
                self._malformed("heartbeat", data)
                return
            self.counters["heartbeat_rx"] += 1
            self._last_hb_s = self.clock.now_s()
            state = data[0] & 0x7F
            if state == C.NMT_OPERATIONAL:
                self._seen_operational = True
            elif self._seen_operational:       # before the start took effect, pre-operational is normal
                self._set_fault("sensor_reset" if state == C.NMT_BOOTUP else "not_operational")

    def _on_emcy(self, can_id: int, data: Any, timestamp: float) -> None:
        data = bytes(data)
        with self._lock:
            if not self._running:
                return
            if len(data) != 8:
                self._malformed("EMCY", data)
                return
            self.counters["emcy"] += 1
            code, = struct.unpack_from("<H", data)
            if code != C.EMCY_ERROR_RESET:
                self._set_fault(f"emcy:0x{code:04X}")

    def _on_other(self, can_id: int, data: Any, timestamp: float) -> None:
        with self._lock:
            self.counters["unexpected"] += 1
