"""Wheel profile ``rwdither-nsp``: this project's own NSP dialect (configs/nsp.yaml; docs/serial_wheel.md).

Every serial profile module (``harness/wheel_<profile>.py``, the profile's name with ``-`` as ``_``)
offers the same five functions, which the bench rigs and ``rwdither emulate`` call through
``harness.wheels.serial_module``:

* ``params(section, path)``: the validated ``serial_wheel`` section (has ``poll_hz``);
* ``driver(params, tach_format, clock, *, threaded, transport)``: the flight code's wheel backend;
* ``emulated(wheel_params, *, rate_rad_s)``: an in-process emulator with ``loopback(clock)`` (the
  driver's transport), ``wheel`` (the simulated wheel) and ``counters``;
* ``open_pty(wheel_params, *, rate_rad_s, baudrate, faults)``: the emulator on a pty -> (device, path);
  the device has ``start()``, ``stop()``, ``wheel`` and ``counters``;
* ``link_settings(baudrate)``: the ``serial_wheel`` poll settings beyond the defaults a bench needs at
  that rate (``ValueError`` naming the rate when none fits).
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def params(section: Mapping[str, Any], path: str = "serial_wheel"):
    from rwdither.drivers.nsp_wheel import SerialWheelParams
    return SerialWheelParams.from_mapping(section, path)


def driver(p, tach_format, clock, *, threaded: bool = False, transport=None):
    from rwdither.drivers.nsp import NspTable
    from rwdither.drivers.nsp_wheel import NspWheel
    return NspWheel(p, NspTable.load(), tach_format, clock, threaded=threaded, transport=transport)


def emulated(wheel_params, *, rate_rad_s: float = 0.0):
    from rwdither.sim.nsp_wheel_device import NspWheelDevice
    return NspWheelDevice(None, wheel_params, rate_rad_s=rate_rad_s)


def open_pty(wheel_params, *, rate_rad_s: float = 0.0, baudrate: int = 115200, faults=()):
    from rwdither.sim.nsp_wheel_device import NspWheelDevice
    return NspWheelDevice.open_pty(wheel_params, baudrate=baudrate, faults=list(faults), rate_rad_s=rate_rad_s)


def link_settings(baudrate: int) -> dict[str, float]:
    from rwdither.harness.emulate import serial_link_settings
    return serial_link_settings(baudrate)
