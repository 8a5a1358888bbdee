"""A simulated CiA 404 measuring device (reaction-torque sensor) on a CANopen bus.

``SimCia404Sensor`` is a canopen ``LocalNode`` with a small object dictionary built here (the
objects ``drivers.cia404_sensor`` reads and writes): device type 0x1000 (profile 404), error
register, heartbeat producer 0x1017, identity 0x1018, TPDO1 communication 0x1800 and mapping
0x1A00 (writable; default: 0x9130:01 INTEGER32 and 0x6150:01 status, every SYNC), and for each
of ``channels`` analogue inputs the process value as 0x6130 (REAL32), 0x7130 (INTEGER16) and
0x9130 (INTEGER32), 0x6131 physical unit (prefix ``prefix_exp``, default milli: the PV is in
mN-m), 0x6132 decimal digits (default 3) and 0x6150 AI status.

On each SYNC (in OPERATIONAL) it samples ``source()`` (N-m; channel 1, the others read 0),
writes the PV objects and the status (positive / negative overload when an integer PV clips),
sends its heartbeat when due (before the TPDO, like the drive) and then TPDO1 as mapped. It
joins a ``canopen.Network`` it is given (shared with ``sim.cia402_drive.SimCia402Drive``: pass
``drive.network``, and start it after the drive, so its SYNC handler runs after the drive's and
the torque it samples is the one at the SYNC instant) or makes one on a python-can bus.

``heartbeat_clock="sync"`` (default) runs the heartbeat on SYNC count x ``1/cycle_hz`` (lockstep
runs repeat exactly); ``"wall"`` on a thread (the emulator, whose master may be silent).

Fault injection, immediate: ``stop_tpdo`` / ``resume_tpdo``, ``stop_heartbeat`` /
``resume_heartbeat``, ``send_malformed(n, kind)`` (``tpdo_dlc``, ``heartbeat_dlc``, ``emcy_dlc``,
``tpdo_nan``), ``emit_emcy(code)``.
"""
from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from typing import Any

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable
from canopen.objectdictionary import datatypes as dt
from rwdither.drivers import cia402 as C
from rwdither.sim.canopen_node import EmulatedNode

log = logging.getLogger(__name__)


class S:
    """The CiA 404 objects this device has (written here from the profile, apart from the driver's
    ``drivers.cia404_sensor``: the tests then check the driver against an independent device)."""

    DEVICE_PROFILE_CIA404 = 404
    AI_INPUT_PV_REAL32 = 0x6130
    AI_PHYSICAL_UNIT_PV = 0x6131
    AI_DECIMAL_DIGITS_PV = 0x6132
    AI_STATUS = 0x6150
    AI_INPUT_PV_INT16 = 0x7130
    AI_INPUT_PV_INT32 = 0x9130
    AI_STATUS_NOT_VALID = 0x01
    AI_STATUS_POSITIVE_OVERLOAD = 0x02
    AI_STATUS_NEGATIVE_OVERLOAD = 0x04
    TPDO1_COMMUNICATION = 0x1800
    TPDO1_MAPPING = 0x1A00
    PDO_COB_INVALID = 0x80000000
    #: default TPDO1 mapping: 0x9130:01 (32 bit), 0x6150:01 (8 bit)
    DEFAULT_MAPPING = ((0x9130 << 16) | (1 << 8) | 32, (0x6150 << 16) | (1 << 8) | 8)

    @staticmethod
    def unit_prefix(unit: int) -> tuple[int, int]:
        """0x6131 -> (signed power of ten in byte 3, SI unit code in byte 2)."""
        p = (unit >> 24) & 0xFF
        return (p - 256 if p >= 128 else p), (unit >> 16) & 0xFF

VENDOR_ID = 0x00525744          # "RWD"
PRODUCT_CODE = 0x0404


def _var(name: str, index: int, sub: int, data_type: int, default: int | float, access: str = "rw",
         mappable: bool = False) -> ODVariable:
    v = ODVariable(name, index, sub)
    v.data_type = data_type
    v.default = default        # type: ignore[assignment]  # canopen types it int; a REAL32's is a float
    v.access_type = access
    v.pdo_mappable = mappable
    return v


def _array(od: ObjectDictionary, name: str, index: int, data_type: int, n: int, default: int | float,
           access: str = "rw", mappable: bool = False) -> None:
    a = ODArray(name, index)
    a.add_member(_var("Highest sub-index supported", index, 0, dt.UNSIGNED8, n, "ro"))
    for i in range(1, n + 1):
        a.add_member(_var(f"{name} {i}", index, i, data_type, default, access, mappable))
    od.add_object(a)


def object_dictionary(node_id: int, channels: int = 1, prefix_exp: int = -3, decimal_digits: int = 3,
                      unit_code: int = 0x21, fixed_mapping: bool = False) -> ObjectDictionary:
    """The sensor's object dictionary (see the module docstring); ``fixed_mapping``: 0x1A00 read-only,
    as on devices whose TPDO layout is fixed."""
    od = ObjectDictionary()
    od.add_object(_var("Device type", C.DEVICE_TYPE, 0, dt.UNSIGNED32, (1 << 16) | S.DEVICE_PROFILE_CIA404, "ro"))
    od.add_object(_var("Error register", 0x1001, 0, dt.UNSIGNED8, 0, "ro"))
    od.add_object(_var("Producer heartbeat time", C.HEARTBEAT_PRODUCER, 0, dt.UNSIGNED16, 0))
    ident = ODRecord("Identity object", 0x1018)
    for sub, name, val in ((0, "Highest sub-index supported", 4), (1, "Vendor-ID", VENDOR_ID),
                           (2, "Product code", PRODUCT_CODE), (3, "Revision number", 0x00010000),
                           (4, "Serial number", 1)):
        ident.add_member(_var(name, 0x1018, sub, dt.UNSIGNED8 if sub == 0 else dt.UNSIGNED32, val, "ro"))
    od.add_object(ident)
    comm = ODRecord("TPDO1 communication parameter", S.TPDO1_COMMUNICATION)
    for sub, name, typ, val in ((0, "Highest sub-index supported", dt.UNSIGNED8, 5),
                                (1, "COB-ID", dt.UNSIGNED32, C.COB_TPDO1 + node_id),
                                (2, "Transmission type", dt.UNSIGNED8, 1),
                                (3, "Inhibit time", dt.UNSIGNED16, 0),
                                (5, "Event timer", dt.UNSIGNED16, 0)):
        comm.add_member(_var(name, S.TPDO1_COMMUNICATION, sub, typ, val, "ro" if sub == 0 else "rw"))
    od.add_object(comm)
    mapping = ODRecord("TPDO1 mapping parameter", S.TPDO1_MAPPING)
    default_map = S.DEFAULT_MAPPING
    acc = "ro" if fixed_mapping else "rw"
    mapping.add_member(_var("Number of mapped objects", S.TPDO1_MAPPING, 0, dt.UNSIGNED8, len(default_map), acc))
    for i in range(1, 9):
        mapping.add_member(_var(f"Mapped object {i}", S.TPDO1_MAPPING, i, dt.UNSIGNED32,
                                default_map[i - 1] if i <= len(default_map) else 0, acc))
    od.add_object(mapping)
    unit = ((prefix_exp & 0xFF) << 24) | ((unit_code & 0xFF) << 16)
    _array(od, "AI input PV", S.AI_INPUT_PV_REAL32, dt.REAL32, channels, 0.0, "ro", True)
    _array(od, "AI physical unit PV", S.AI_PHYSICAL_UNIT_PV, dt.UNSIGNED32, channels, unit)
    _array(od, "AI decimal digits PV", S.AI_DECIMAL_DIGITS_PV, dt.UNSIGNED8, channels, decimal_digits)
    _array(od, "AI status", S.AI_STATUS, dt.UNSIGNED8, channels, 0, "ro", True)
    _array(od, "AI input PV integer16", S.AI_INPUT_PV_INT16, dt.INTEGER16, channels, 0, "ro", True)
    _array(od, "AI input PV integer32", S.AI_INPUT_PV_INT32, dt.INTEGER32, channels, 0, "ro", True)
    return od


class SimCia404Sensor(EmulatedNode):
    """A CiA 404 torque sensor node serving ``source()`` (N-m) by TPDO1 on SYNC.

    ``network_or_bus``: a connected ``canopen.Network`` (shared) or a python-can bus (own
    ``Network``). ``fixed_mapping``: TPDO1's mapping read-only. ``noise_nm``: Gaussian noise on the
    reading (seeded by ``seed``).
    ``counters``: sync_rx, tpdo_tx, heartbeat_tx, emcy_tx, nmt_rx, malformed_rx, send_errors.
    """

    kind = "cia404"

    def __init__(self, network_or_bus: canopen.Network | can.BusABC, node_id: int,
                 source: Callable[[], float], *, cycle_hz: float = 100.0, channels: int = 1,
                 prefix_exp: int = -3, decimal_digits: int = 3, heartbeat_clock: str = "sync",
                 noise_nm: float = 0.0, seed: int = 0, fixed_mapping: bool = False) -> None:
        node = canopen.LocalNode(int(node_id), object_dictionary(int(node_id), channels, prefix_exp,
                                                                 decimal_digits, fixed_mapping=fixed_mapping))
        super().__init__(network_or_bus, node_id, node, heartbeat_clock=heartbeat_clock)
        self.source = source
        self.period_s = 1.0 / float(cycle_hz)
        self.noise_nm = float(noise_nm)
        import random
        self._rng = random.Random(seed)
        self._sync_count = 0
        self._hb_last_t_s = -math.inf
        self.last_torque_nm = 0.0

    # ---------------------------------------------------------------- state
    def _od(self, index: int, sub: int) -> Any:
        obj = self.node.object_dictionary[index]
        return obj if isinstance(obj, ODVariable) else obj[sub]

    def load(self, index: int, sub: int = 0) -> Any:
        return self._od(index, sub).decode_raw(self.node.get_data(index, sub))

    _load = load

    def store(self, index: int, value: Any, sub: int = 0) -> None:
        self.node.data_store.setdefault(index, {})[sub] = self._od(index, sub).encode_raw(value)

    # ---------------------------------------------------------------- fault injection
    def emit_emcy(self, code: int, register: int = C.ERR_REG_GENERIC) -> None:
        self._send(C.COB_EMCY + self.node_id, C.encode_emcy(code, register, b""))
        self.counters["emcy_tx"] += 1

    def _malformed_frames(self) -> dict[str, tuple[int, bytes]]:
        """``send_malformed`` kinds: ``tpdo_dlc`` (TPDO1 3 bytes long), ``tpdo_nan`` (a REAL32 NaN PV
        where a float is mapped, else the wrong length), ``heartbeat_dlc`` (no data), ``emcy_dlc``
        (2 bytes)."""
        cob_tpdo = self.load(S.TPDO1_COMMUNICATION, 1) & 0x7FF
        return {"tpdo_dlc": (cob_tpdo, b"\x01\x02\x03"),
                "tpdo_nan": (cob_tpdo, struct.pack("<f", math.nan) + b"\x00"),
                **super()._malformed_frames()}

    # ---------------------------------------------------------------- bus (sim.canopen_node: NMT, send)
    def _wall_heartbeat(self) -> None:
        while not self._wall_stop.is_set():
            period = self._heartbeat_period_s()
            if period <= 0:
                self._wall_stop.wait(0.05)
                continue
            with self._lock:
                self._send_heartbeat()
            self._wall_stop.wait(period)

    def _sample(self) -> None:
        """The PV objects of channel 1 from ``source()``."""
        try:
            torque = float(self.source())
        except Exception as e:                      # the source must not stop the bus thread
            log.debug("sensor %d: source failed: %s", self.node_id, e)
            torque = math.nan
        if self.noise_nm:
            torque += self._rng.gauss(0.0, self.noise_nm)
        self.last_torque_nm = torque
        prefix, _ = S.unit_prefix(self.load(S.AI_PHYSICAL_UNIT_PV, 1))
        digits = self.load(S.AI_DECIMAL_DIGITS_PV, 1)
        status = 0
        if not math.isfinite(torque):
            status = S.AI_STATUS_NOT_VALID
            pv = 0.0
        else:
            pv = torque / 10.0 ** prefix             # in the unit of 0x6131
        self.store(S.AI_INPUT_PV_REAL32, pv, 1)
        counts = pv * 10.0 ** digits
        for index, lim in ((S.AI_INPUT_PV_INT16, 0x7FFF), (S.AI_INPUT_PV_INT32, 0x7FFFFFFF)):
            c = int(round(max(-lim - 1, min(lim, counts))))
            self.store(index, c, 1)
        if counts > 0x7FFFFFFF:
            status |= S.AI_STATUS_POSITIVE_OVERLOAD
        elif counts < -0x80000000:
            status |= S.AI_STATUS_NEGATIVE_OVERLOAD
        mapped_int16 = any((e >> 16) == S.AI_INPUT_PV_INT16 for e in self._mapping())
        if mapped_int16 and not -0x8000 <= counts <= 0x7FFF:
            status |= S.AI_STATUS_POSITIVE_OVERLOAD if counts > 0 else S.AI_STATUS_NEGATIVE_OVERLOAD
        self.store(S.AI_STATUS, status, 1)

    def _mapping(self) -> list[int]:
        n = self.load(S.TPDO1_MAPPING, 0)
        return [self.load(S.TPDO1_MAPPING, i) for i in range(1, min(n, 8) + 1)]

    def _send_tpdo(self) -> None:
        cob = self.load(S.TPDO1_COMMUNICATION, 1)
        if self._tpdo_stopped or cob & S.PDO_COB_INVALID:
            return
        tt = self.load(S.TPDO1_COMMUNICATION, 2)
        if not 1 <= tt <= 240 or self._sync_count % tt:
            return
        data = b""
        for entry in self._mapping():
            index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            try:
                raw = self.node.get_data(index, sub)
            except Exception:              # a mapping to a missing object sends zeros
                raw = bytes(bits // 8)
            data += raw[:bits // 8]
        self._send(cob & 0x7FF, data[:8])
        self.counters["tpdo_tx"] += 1

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.counters["sync_rx"] += 1
            self._sync_count += 1
            if self._nmt != C.NMT_OPERATIONAL:
                if self.heartbeat_clock == "sync":
                    self._heartbeat_on_sync()
                return
            self._sample()
            if self.heartbeat_clock == "sync":
                self._heartbeat_on_sync()
            self._send_tpdo()

    def _heartbeat_on_sync(self) -> None:
        hb = self._heartbeat_period_s()
        t = (self._sync_count - 1) * self.period_s
        if hb > 0 and t - self._hb_last_t_s >= hb - 1e-9:
            self._hb_last_t_s = t
            self._send_heartbeat()
