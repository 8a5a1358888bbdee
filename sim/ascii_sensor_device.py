"""Simulated ASCII streaming torque sensor: one reading per line on a pty.

The sampling, noise, saturation, threading and line faults are ``sim.torque_sensor_device``'s
(``TorqueSensorDevice``); only the wire format differs: each sample is one line
``fmt.format(value=torque_nm, status=WORD)`` + the terminator, ``WORD`` being ``OK``, ``OVR``
(saturated at ``full_scale_nm``), ``ERR`` (the source failed) or both as ``ERR``. The default
``+0.012345 N.m OK\\r\\n`` matches ``drivers.ascii_sensor.DEFAULT_PATTERN``.

``corrupt_next_crc()`` (the name shared with the frame device) here mangles the next line's
value into characters that are not a number; ``truncate_next(n)`` cuts the next line's last
``n`` bytes, terminator included, so it runs into the following line; ``inject_garbage(n)``
writes random bytes.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rwdither.drivers.torque_protocol import DeviceStatus
from rwdither.sim.torque_sensor_device import TorqueSensorDevice

DEFAULT_FORMAT = "{value:+.6f} N.m {status}"
TERMINATORS = {"crlf": b"\r\n", "lf": b"\n", "cr": b"\r"}


class AsciiSensorDevice(TorqueSensorDevice):
    """A torque sensor printing one line per sample (see the module docstring)."""

    def __init__(self, write: Callable[[bytes], object], source: Callable[[], float],
                 rate_hz: float = 100.0, noise_nm: float = 0.0, seed: int = 1, *,
                 full_scale_nm: float = 2.0, fmt: str = DEFAULT_FORMAT, terminator: str = "crlf",
                 value_scale: float = 1.0) -> None:
        super().__init__(write, source, rate_hz, noise_nm, seed, full_scale_nm=full_scale_nm)
        fmt.format(value=0.0, status="OK")          # a bad format fails here, not on the thread
        self.fmt = fmt
        self.terminator = TERMINATORS[terminator]
        self.value_scale = float(value_scale)       # printed value = torque_nm / value_scale
        self._truncate = 0

    def truncate_next(self, n_bytes: int = 3) -> None:
        self._truncate = int(n_bytes)

    def _encode(self, seq: int, t_us: int, torque_nm: float, status: int, corrupt: bool) -> bytes:
        word = ("ERR" if status & (DeviceStatus.SENSOR_FAULT | DeviceStatus.NOT_READY)
                else "OVR" if status & DeviceStatus.OVERRANGE else "OK")
        line = self.fmt.format(value=torque_nm / self.value_scale, status=word)
        if corrupt:
            line = line.replace(".", "#", 1).replace("0", "O")
        out = line.encode("ascii") + self.terminator
        if self._truncate:
            out, self._truncate = out[:-self._truncate], 0
        return out

    @classmethod
    def open_pty(cls, source: Callable[[], float], rate_hz: float = 100.0, noise_nm: float = 0.0,
                 seed: int = 1, **kw: Any) -> tuple[AsciiSensorDevice, str]:
        dev, path = super().open_pty(source, rate_hz, noise_nm, seed, **kw)
        return dev, path
