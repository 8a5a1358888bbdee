"""Simulated reaction-torque sensor that speaks the real serial protocol (``drivers.torque_protocol``).

The device samples ``source()`` (the true reaction torque, N-m), adds seeded Gaussian noise,
saturates at ``full_scale_nm`` (status OVERRANGE) and writes one 16-byte frame per sample through
``write(bytes)``. It is a ``drivers.base.PeriodicDevice`` whose one cycle is ``emit_once(t_s)``: on its
own thread at ``rate_hz`` (``start()``: absolute deadlines, whole periods skipped on a host overrun
and counted in ``overruns``, without using up sequence numbers) or one sample at a time in lockstep
(``emit_once(t_s)`` or ``cycle_once(t_s)``).

``open_pty`` presents the device on a pseudo-terminal: the driver opens the returned slave path
exactly as it would open ``/dev/ttyUSB0``.

Faults are injected from outside the flight code:
  ``go_silent()`` / ``resume()``  line outage: the device keeps sampling and counting sequence
                                  numbers, nothing reaches the wire (the receiver sees a gap)
  ``skip_next(n)``                drop the next n frames (sequence numbers advance: a gap of n)
  ``inject_garbage(n_bytes)``     write n random bytes (may contain 0x00) between frames
  ``corrupt_next_crc()``          the next frame goes out with a wrong CRC
"""
from __future__ import annotations

import errno
import logging
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
from cobs import cobs
from rwdither.drivers.base import PeriodicDevice
from rwdither.drivers.torque_protocol import DeviceStatus, encode_packet
from rwdither.fsw.clock import Clock, MonotonicClock
from rwdither.sim.serial_pty import close_fds, master_writer, open_raw_pty

log = logging.getLogger(__name__)


class TorqueSensorDevice(PeriodicDevice):
    """A reaction-torque sensor streaming frames.

    ``write(data: bytes)`` puts bytes on the line (may raise; counted in ``counters["write_errors"]``).
    ``source() -> float`` is the true torque in N-m at the moment of sampling (an exception sets
    status SENSOR_FAULT). ``gain`` and ``offset_nm`` map it to the reported value ``gain * torque +
    offset_nm`` (1 and 0: a true sensor). ``noise_nm`` is the 1-sigma Gaussian noise, drawn from
    ``numpy.random.default_rng`` seeded with ``seed`` (garbage bytes come from an independent
    stream of the same seed, so injecting garbage does not change the noise sequence). ``clock``:
    the device time of the own thread (default: a real-time clock at 0 s when ``start()`` is called).
    """

    device_name = "torque-sensor-device"

    def __init__(self, write: Callable[[bytes], object], source: Callable[[], float],
                 rate_hz: float = 100.0, noise_nm: float = 0.0, seed: int = 1, *,
                 full_scale_nm: float = 2.0, gain: float = 1.0, offset_nm: float = 0.0,
                 clock: Clock | None = None) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if not noise_nm >= 0:
            raise ValueError(f"noise_nm must be >= 0, got {noise_nm!r}")
        if not full_scale_nm > 0:
            raise ValueError(f"full_scale_nm must be > 0, got {full_scale_nm!r}")
        self._write = write
        self.source = source
        self.rate_hz = float(rate_hz)
        self.noise_nm = float(noise_nm)
        self.full_scale_nm = float(full_scale_nm)
        self.gain = float(gain)              # reports gain * source + offset_nm: a mis-wired, mis-scaled
        self.offset_nm = float(offset_nm)    # or offset sensor (the bench calibration's tests)
        noise_seq, garbage_seq = np.random.SeedSequence(seed).spawn(2)
        self._rng = np.random.default_rng(noise_seq)
        self._garbage_rng = np.random.default_rng(garbage_seq)
        self.seq = 0                      # sequence number of the next sample
        self.counters: dict[str, int] = {k: 0 for k in (
            "samples", "frames_sent", "frames_suppressed", "garbage_bytes", "crc_corrupted",
            "write_errors", "source_errors", "overruns")}
        self._own_clock = clock is None
        super().__init__(clock if clock is not None else MonotonicClock(), 1.0 / self.rate_hz, threaded=True)
        self._silent = False
        self._skip = 0
        self._corrupt_next = False
        self._lock = threading.Lock()     # one frame or garbage burst on the line at a time
        self._fds: tuple[int, int] | None = None
        self.slave_path: str | None = None

    # ---------------------------------------------------------------- pty
    @classmethod
    def open_pty(cls, source: Callable[[], float], rate_hz: float = 100.0, noise_nm: float = 0.0,
                 seed: int = 1, **kw: Any) -> tuple[TorqueSensorDevice, str]:
        """A device writing to the master side of a new pty; returns ``(device, slave_path)``.

        The slave is set raw (no echo, no line discipline, 8-bit clean). The master is
        non-blocking: when nobody reads and the pty buffer fills, frames are dropped and counted
        in ``write_errors`` rather than stalling the device. ``close()`` releases both ends.
        ``kw`` go to the constructor (a subclass's own options).
        """
        master, slave, path = open_raw_pty(blocking=False)
        dev = cls(master_writer(master), source, rate_hz=rate_hz, noise_nm=noise_nm, seed=seed, **kw)
        # The device keeps its own slave fd open so the pty (and its raw settings) persists while
        # a driver closes and reopens the path.
        dev._fds = (master, slave)
        dev.slave_path = path
        return dev, path

    # ---------------------------------------------------------------- lifecycle
    # ``start()`` streams at ``rate_hz`` on the own thread; ``stop()`` ends it (idempotent), the line
    # stays open and ``start()`` may be called again.
    def _open(self) -> None:
        """Device time (``t_device_us``) counts from ``start()`` (with the default clock)."""
        if self._own_clock:
            self.clock = MonotonicClock()

    def _cycle(self, t_s: float) -> None:
        self.emit_once(t_s)

    def close(self) -> None:
        """Stop and release the pty (the driver then sees the port vanish). Idempotent."""
        self.stop()
        fds, self._fds = self._fds, None
        close_fds(fds or ())

    def __enter__(self) -> TorqueSensorDevice:
        """Does not start streaming (a lockstep user calls ``emit_once``); leaving it ``close()``s."""
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- faults
    def go_silent(self) -> None:
        """Line outage: keep sampling and counting, send nothing until ``resume()``."""
        self._silent = True

    def resume(self) -> None:
        self._silent = False

    @property
    def is_silent(self) -> bool:
        return self._silent

    def skip_next(self, n: int = 1) -> None:
        """Drop the next ``n`` frames (their sequence numbers are used up: a gap of ``n``)."""
        self._skip += int(n)

    def corrupt_next_crc(self) -> None:
        """Send the next frame with its CRC inverted (the receiver must count one CRC error)."""
        self._corrupt_next = True

    def inject_garbage(self, n_bytes: int) -> bytes:
        """Write ``n_bytes`` uniformly random bytes (0x00 included) now; returns them."""
        junk = self._garbage_rng.integers(0, 256, size=int(n_bytes), dtype=np.uint8).tobytes()
        if junk:
            self._send(junk)
            self.counters["garbage_bytes"] += len(junk)
        return junk

    # ---------------------------------------------------------------- sampling
    def emit_once(self, t_s: float) -> bytes | None:
        """Take one sample at device time ``t_s`` and send it; returns the frame or None if not sent.

        The sequence number advances whether or not the frame reaches the line.
        """
        status = DeviceStatus.OK
        try:
            torque = float(self.source())
            if not math.isfinite(torque):
                raise ValueError(f"non-finite source torque {torque!r}")
            torque = self.gain * torque + self.offset_nm
        except Exception as e:                          # a broken source is a sensor fault, not a crash
            self.counters["source_errors"] += 1
            if self.counters["source_errors"] == 1:
                log.warning("torque sensor device: source failed: %r", e)
            torque, status = 0.0, DeviceStatus.SENSOR_FAULT
        if self.noise_nm > 0.0:
            torque += self.noise_nm * float(self._rng.standard_normal())
        if abs(torque) > self.full_scale_nm:
            torque = math.copysign(self.full_scale_nm, torque)
            status |= DeviceStatus.OVERRANGE
        seq = self.seq
        self.seq = (self.seq + 1) % 65536
        self.counters["samples"] += 1
        t_us = int(math.floor(t_s * 1e6))
        if self._silent or self._skip > 0:
            if not self._silent:
                self._skip -= 1
            self.counters["frames_suppressed"] += 1
            return None
        corrupt, self._corrupt_next = self._corrupt_next, False
        if corrupt:
            self.counters["crc_corrupted"] += 1
        frame = self._encode(seq, t_us, torque, int(status), corrupt)
        if self._send(frame):
            self.counters["frames_sent"] += 1
            return frame
        return None

    def _encode(self, seq: int, t_us: int, torque_nm: float, status: int, corrupt: bool) -> bytes:
        """One sample on the wire (this protocol: a COBS frame; ``corrupt``: its CRC inverted).
        A device speaking another stream format overrides this."""
        packet = bytearray(encode_packet(seq, t_us, torque_nm, status))
        if corrupt:
            packet[-2] ^= 0xFF
            packet[-1] ^= 0xFF
        return cobs.encode(bytes(packet)) + b"\x00"

    def _send(self, data: bytes) -> bool:
        with self._lock:
            try:
                self._write(data)
                return True
            except OSError as e:
                self.counters["write_errors"] += 1
                n = self.counters["write_errors"]
                if n & (n - 1) == 0 and e.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                    log.warning("torque sensor device: write failed: %r (#%d)", e, n)
                return False
