"""Reaction-torque sensor on a serial port (pyserial), speaking ``drivers.torque_protocol``.

``SerialTorqueSensor`` is a ``fsw.interfaces.TorqueSensor``. It opens any pyserial URL (a device
such as ``/dev/ttyUSB0``, a pty path, ``socket://127.0.0.1:port``, ``loop://``), decodes the frame
stream and serves the newest sample. Samples are time-stamped on arrival with the injected clock
(``clock.now_s()`` when the bytes were read) and carry the device's sequence number.

It is a ``drivers.base.PeriodicDevice`` whose one cycle reads what is waiting without blocking
and decodes it: on its own thread every ``min(timeout_s, READ_PERIOD_S)`` (``threaded=True``) or in
lockstep (``threaded=False``: ``poll()`` is ``cycle_once(clock.now_s())``; ``read_torque()`` polls
first). Serial errors never propagate out of ``read_torque``/``poll``: they are counted, logged
(throttled), the port is closed and reopened after ``reopen_interval_s``.
"""
from __future__ import annotations

import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import serial
from rwdither.drivers.base import DriverError, PeriodicDevice
from rwdither.drivers.torque_protocol import SEQ_MODULUS, DecodedSample, FrameDecoder
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, build_table, integer, num, text
from rwdither.fsw.interfaces import SampleStatus, TorqueSample

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TorqueSensorParams:
    """Serial reaction-torque sensor (config section ``torque_sensor``).

    The reported torque is ``torque_nm = scale * raw - offset_nm`` where ``raw`` is the frame's
    float32 value: ``scale`` converts sensor units to N-m and ``offset_nm`` is the reading (N-m,
    after scaling) at zero torque, subtracted.
    """

    port: str = text(doc="pyserial URL: /dev/ttyUSB0, a pty path, socket://127.0.0.1:5000, loop://")
    baudrate: int = integer(ge=1200, le=4_000_000, doc="line rate, bit/s (ignored by socket://)", default=115200)
    timeout_s: float = num(gt=0, le=5, doc="threaded: the longest the port goes unread (the read "
                                           "period is the smaller of this and 5 ms)", default=0.05)
    stale_after_s: float = num(gt=0, le=60, doc="no frame for this long -> silent", default=0.1)
    scale: float = num(doc="N-m per sensor unit", default=1.0)
    offset_nm: float = num(doc="zero-torque reading, subtracted", default=0.0)

    def validate(self, path: str) -> None:
        if not self.port.strip():
            raise ConfigError(f"{path}.port: must not be empty")
        if self.scale == 0.0:
            raise ConfigError(f"{path}.scale: must be non-zero")


def load_params(data: Mapping[str, Any], path: str = "torque_sensor") -> TorqueSensorParams:
    """Validate a ``torque_sensor`` mapping; absent optional keys take their fields' defaults.

    Raises ``ConfigError`` naming the field (``torque_sensor.baudrate: must be >= 1200, got 9``).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: must be a mapping, got {type(data).__name__}")
    return build_table(TorqueSensorParams, data, path)


COUNTER_NAMES = (
    "frames",          # accepted frames
    "crc_errors",      # frames rejected by the CRC
    "bad_length",      # chunks of the wrong length
    "cobs_errors",     # chunks that are not valid COBS
    "bad_version",     # CRC-valid frames of another protocol version
    "garbage_bytes",   # received bytes not part of an accepted frame
    "tail_recoveries", # frames recovered from the end of an over-long chunk (garbage ran into them)
    "gaps",            # device sequence numbers missed (modulo 2**16)
    "duplicates",      # frames repeating the previous sequence number (dropped)
    "seq_resets",      # backward jumps of more than half the sequence range (device restart)
    "status_errors",   # samples whose device status byte was not OK
    "range_errors",    # samples with a non-finite torque value
    "overwritten",     # samples replaced by a newer one before read_torque collected them
    "timeouts",        # transitions into the silent state (one per outage)
    "serial_errors",   # pyserial / OS exceptions on open, read or close
    "reopens",         # successful reopens after an error
)


READ_PERIOD_S = 0.005
"""A threaded serial sensor reads the port (non-blocking) at most this long apart."""


class SensorSupervision(PeriodicDevice):
    """What every torque-sensor driver shares (native, ASCII, Modbus): the device base (lifecycle,
    context manager, own thread), the lockstep ``poll()``, the HAL's ``read_torque``, and the silence
    and fault supervision.

    The driver writes ``_open()``, ``_cycle(t_s)`` (read or transact what is due, leaving the number
    of new samples in ``_new_samples``) and ``_close()``, and keeps ``params.stale_after_s``,
    ``counters`` (with ``timeouts``), a ``_lock``, ``_started_s``, ``_last_frame_s`` (time of the newest valid reading),
    ``_latest`` (the newest sample not yet collected), ``_last`` (the newest sample), ``_fault`` (a
    latched port error) and ``_silent_latched``. ``_SILENCE`` says what was missing, in the log
    line of an outage."""

    _SILENCE = "no frame"
    params: Any
    counters: dict[str, int]
    _lock: Any
    _new_samples: int = 0
    _started_s: float | None
    _last_frame_s: float | None
    _last: TorqueSample | None
    _fault: str | None
    _silent_latched: bool
    _latest: TorqueSample | None

    def poll(self) -> int:
        """Lockstep: one cycle now (``cycle_once(clock.now_s())``); returns the new samples.

        A threaded driver's own cycle owns the port: there ``poll()`` does nothing and returns 0.
        Never raises.
        """
        if not self._running or self.threaded:
            return 0
        self._new_samples = 0
        self.cycle_once(self.clock.now_s())
        return self._new_samples

    def read_torque(self) -> TorqueSample | None:
        """The newest sample that arrived since the previous call, else ``None``.

        In lockstep mode this first ``poll()``s. Never raises.
        """
        if not self.threaded and self._running:
            self.poll()
        with self._lock:
            s, self._latest = self._latest, None
        self._update_silent(self.clock.now_s())
        return s

    @property
    def silent(self) -> bool:
        """True when no valid reading arrived for more than ``stale_after_s`` (or not running)."""
        now = self.clock.now_s()
        self._update_silent(now)        # so the outage is counted the moment anyone sees it
        return self._is_silent(now)

    @property
    def fault(self) -> str | None:
        """None while readings flow; else ``"silent"`` or the last port error text."""
        if self._fault is not None:
            return self._fault
        return "silent" if self.silent else None

    @property
    def last_sample(self) -> TorqueSample | None:
        """The newest sample ever received (not consumed by ``read_torque``)."""
        return self._last

    def _is_silent(self, now_s: float) -> bool:
        if not self._running:
            return True
        ref = self._last_frame_s if self._last_frame_s is not None else self._started_s
        return ref is None or (now_s - ref) > self.params.stale_after_s

    def _update_silent(self, now_s: float) -> None:
        # Called from the reader thread and from read_torque(): the latch is checked under the lock
        # so one outage counts one timeout.
        with self._lock:
            if self._running and self._is_silent(now_s):
                if not self._silent_latched:
                    self._silent_latched = True
                    self.counters["timeouts"] += 1
                    self._log_throttled("timeouts", self.counters["timeouts"],
                                        f"torque sensor: silent ({self._SILENCE} for > "
                                        f"{self.params.stale_after_s:g} s)")
            else:
                self._silent_latched = False

    @staticmethod
    def _log_throttled(name: str, count: int, msg: str) -> None:
        # Log the 1st, 2nd, 4th, 8th ... occurrence: a storm stays visible but cannot flood the log.
        if count & (count - 1) == 0:
            log.warning("%s (%s #%d)", msg, name, count)


class SerialTorqueSensor(SensorSupervision):
    """Serial reaction-torque sensor driver; implements ``TorqueSensor.read_torque()``.

    ``clock`` is any object with ``now_s()`` (mission time, s); it time-stamps samples on arrival
    and measures silence. ``counters`` (dict, cumulative) holds ``COUNTER_NAMES``.

    Lifecycle: ``start()`` opens the port (``DriverError`` with the pyserial cause if the first
    open fails) and, when threaded, starts the reader; ``stop()`` is idempotent and safe in
    ``finally``. After start, no method raises on device or line faults.
    """

    device_name = "torque-sensor"

    def __init__(self, params: TorqueSensorParams, clock: Clock, threaded: bool = True,
                 *, reopen_interval_s: float = 0.5) -> None:
        self.params = params
        self.reopen_interval_s = float(reopen_interval_s)
        self.counters: dict[str, int] = {k: 0 for k in self.COUNTER_NAMES}
        super().__init__(clock, min(params.timeout_s, READ_PERIOD_S), threaded=threaded)
        self._decoder = self._make_decoder()
        self._lock = threading.Lock()
        self._ser: Any = None
        self._latest: TorqueSample | None = None       # newest sample not yet collected
        self._last: TorqueSample | None = None         # newest sample ever (for telemetry)
        self._last_device: DecodedSample | None = None
        self._last_seq: int | None = None
        self._last_frame_s: float | None = None
        self._started_s: float | None = None
        self._silent_latched = False
        self._next_reopen_s = 0.0
        self._fault: str | None = None

    COUNTER_NAMES: tuple[str, ...] = COUNTER_NAMES
    DECODER_ERRORS: tuple[str, ...] = ("crc_errors", "bad_length", "cobs_errors", "bad_version")
    """Decoder counters logged (throttled) when they rise."""
    TRACKS_SEQ = True
    """The stream carries device sequence numbers (gaps, duplicates, restarts are counted)."""

    def _make_decoder(self) -> Any:
        """The stream decoder: ``feed(bytes) -> [DecodedSample]``, ``counters``, ``reset(synced)``."""
        return FrameDecoder(synced=False)

    # ---------------------------------------------------------------- the device base
    def _open(self) -> None:
        """``start()``: open the port (``DriverError`` with the pyserial cause if it cannot)."""
        try:
            self._open_port()
        except (serial.SerialException, OSError, ValueError) as e:
            self._count_error("serial_errors", f"open {self.params.port!r} failed: {e}")
            raise DriverError(f"torque sensor: cannot open {self.params.port!r}: {e}") from e
        self._started_s = self.clock.now_s()

    def _close(self) -> None:
        self._close_port()

    def _cycle(self, t_s: float) -> None:
        """One cycle: read whatever bytes are waiting (non-blocking), decode (``_new_samples``).

        Also retries a closed port once ``reopen_interval_s`` has passed on ``clock``. Samples are
        stamped ``clock.now_s()`` when their bytes were read.
        """
        now = self.clock.now_s()
        if self._ser is None:
            self._try_reopen(now)
        n = 0
        if self._ser is not None:
            try:
                waiting = self._ser.in_waiting
                data = self._ser.read(max(waiting, 4096))
            except (serial.SerialException, OSError, ValueError, TypeError) as e:
                self._on_port_error(now, e)
                data = b""
            if data:
                n = self._ingest(data, self.clock.now_s())
        self._new_samples = n
        self._update_silent(self.clock.now_s())

    # ---------------------------------------------------------------- status
    @property
    def last_device_sample(self) -> DecodedSample | None:
        """The newest accepted frame as sent (device seq, device clock, raw value, status)."""
        return self._last_device

    # ---------------------------------------------------------------- internals
    def _open_port(self) -> None:
        p = self.params
        ser = serial.serial_for_url(p.port, baudrate=p.baudrate, timeout=0)     # reads never block
        try:
            # A backlog queued while nobody listened is old news: drop it.
            ser.reset_input_buffer()
        except (serial.SerialException, OSError, NotImplementedError, AttributeError):
            pass
        self._ser = ser
        self._decoder.reset(synced=False)
        self._fault = None
        log.info("torque sensor: opened %s at %d bit/s", p.port, p.baudrate)

    def _close_port(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError) as e:
                self._count_error("serial_errors", f"close failed: {e}")

    def _on_port_error(self, now_s: float, e: BaseException) -> None:
        self._fault = f"serial: {e}"
        self._count_error("serial_errors", f"port {self.params.port!r}: {e!r}; closing, reopen in "
                                           f"{self.reopen_interval_s:g} s")
        self._close_port()
        self._next_reopen_s = now_s + self.reopen_interval_s

    def _try_reopen(self, now_s: float) -> None:
        if now_s < self._next_reopen_s:
            return
        try:
            self._open_port()
        except (serial.SerialException, OSError, ValueError) as e:
            self._fault = f"serial: {e}"
            self._count_error("serial_errors", f"reopen {self.params.port!r} failed: {e}")
            self._next_reopen_s = now_s + self.reopen_interval_s
            return
        self.counters["reopens"] += 1

    def _ingest(self, data: bytes, t_s: float) -> int:
        frames = self._decoder.feed(data)
        for k, v in self._decoder.counters.items():
            if k in self.counters:
                before = self.counters[k]
                # Log when an error count crosses a power of two (1, 2, 4, ...): throttled.
                if k in self.DECODER_ERRORS and v.bit_length() > before.bit_length():
                    log.warning("torque sensor: %s now %d", k, v)
                self.counters[k] = v
        n = 0
        for f in frames:
            s = self._accept(f, t_s)
            if s is not None:
                n += 1
        if frames:
            with self._lock:
                self._last_frame_s = t_s
                self._silent_latched = False
        return n

    def _accept(self, f: DecodedSample, t_s: float) -> TorqueSample | None:
        c = self.counters
        if self.TRACKS_SEQ and self._last_seq is not None:
            delta = (f.seq - self._last_seq) % SEQ_MODULUS
            if delta == 0:
                c["duplicates"] += 1
                return None
            if delta > SEQ_MODULUS // 2:
                c["seq_resets"] += 1
                log.warning("torque sensor: sequence jumped back %d -> %d (device restart?)",
                            self._last_seq, f.seq)
            else:
                c["gaps"] += delta - 1
        self._last_seq = f.seq
        self._last_device = f
        status = SampleStatus.OK
        torque = self.params.scale * f.torque_nm - self.params.offset_nm
        if not math.isfinite(torque):
            c["range_errors"] += 1
            status = SampleStatus.ERROR
            self._log_throttled("range_errors", c["range_errors"],
                                f"torque sensor: non-finite torque {f.torque_nm!r}")
        if f.status != 0:
            c["status_errors"] += 1
            status = SampleStatus.ERROR
            self._log_throttled("status_errors", c["status_errors"],
                                f"torque sensor: device status 0x{f.status:02x}")
        sample = TorqueSample(t_s=t_s, torque_nm=torque, seq=f.seq, status=status)
        with self._lock:
            if self._latest is not None:
                c["overwritten"] += 1
            self._latest = sample
            self._last = sample
        return sample

    def _count_error(self, name: str, msg: str) -> None:
        self.counters[name] += 1
        self._log_throttled(name, self.counters[name], "torque sensor: " + msg)

