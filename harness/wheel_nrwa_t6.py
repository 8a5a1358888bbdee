"""Wheel profile ``nrwa-t6``: the NewSpace Systems NRWA-T6 over NSP, per its ICD (docs/wheels.md).

The five functions of a serial profile (the contract is in ``harness/wheel_rwdither_nsp.py``):
the driver ``drivers.nrwa_t6.NrwaT6Wheel`` and the emulator ``sim.nrwa_t6_device.NrwaT6Device``,
460800 baud by default (``DEFAULT_BAUDRATE``, the ICD's nominal rate).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

DEFAULT_BAUDRATE = 460800
_SLACK_S = 0.005                  # reply-timeout margin over the wire time: pty, two processes
_POLL_HZ = (50.0, 40.0, 30.0, 20.0)


def params(section: Mapping[str, Any], path: str = "serial_wheel"):
    from rwdither.drivers import nrwa_t6
    return nrwa_t6.params(section, path)


def driver(p, tach_format, clock, *, threaded: bool = False, transport=None):
    from rwdither.drivers.nrwa_t6 import NrwaT6Wheel
    return NrwaT6Wheel(p, tach_format, clock, threaded=threaded, transport=transport)


def emulated(wheel_params, *, rate_rad_s: float = 0.0):
    from rwdither.sim.nrwa_t6_device import NrwaT6Device
    return NrwaT6Device(None, wheel_params, rate_rad_s=rate_rad_s)


def open_pty(wheel_params, *, rate_rad_s: float = 0.0, baudrate: int = DEFAULT_BAUDRATE, faults=()):
    from rwdither.sim.nrwa_t6_device import NrwaT6Device
    return NrwaT6Device.open_pty(wheel_params, baudrate=baudrate, faults=list(faults), rate_rad_s=rate_rad_s)


def link_settings(baudrate: int) -> dict[str, float]:
    """The poll settings at ``baudrate``: the longest exchange of a poll (STANDARD telemetry,
    request + reply, SLIP framed, 8N1) plus a margin within the reply timeout, and two timeouts
    within one period (the rule ``serial_wheel`` checks; the third exchange, DIAGNOSTIC-GENERAL,
    comes every 0.1 s only). Empty when the defaults (50 Hz, 8 ms) fit (460800 baud: 0.9 ms per
    exchange); a ``ConfigError`` (a ``ValueError``: exit 2) naming the rate when not even a 20 Hz
    poll fits."""
    from rwdither.drivers.nrwa_t6 import NrwaT6Params, exchanges
    from rwdither.drivers.nsp_wheel import BITS_PER_BYTE
    from rwdither.fsw.config import ConfigError, field_default
    longest = max(req + rep + 4 for req, rep in exchanges().values())
    wire_s = longest * BITS_PER_BYTE / baudrate
    need_s = wire_s + _SLACK_S
    if need_s <= field_default(NrwaT6Params, "reply_timeout_s"):
        return {}
    timeout_s = math.ceil(need_s * 1e4) / 1e4
    for hz in _POLL_HZ:
        if 2.0 * timeout_s < 1.0 / hz:
            return {"poll_hz": hz, "reply_timeout_s": timeout_s}
    raise ConfigError(f"{baudrate} baud is too slow for the NRWA-T6 poll: one exchange takes {wire_s * 1e3:.1f} ms "
                      f"on the wire, and two of them must fit a {1e3 / _POLL_HZ[-1]:.0f} ms period (the wheel's "
                      f"nominal rate is {DEFAULT_BAUDRATE})")
