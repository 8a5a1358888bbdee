"""Wheel profile ``rw4-12``: the Rocket Lab (Sinclair) RW4-12 over NSP per its Software ICD E400281
(``drivers.rw4_12``, ``sim.rw4_12_device``; docs/wheels.md). The five functions of a serial profile
module, as ``harness/wheel_rwdither_nsp.py`` lists them."""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

DEFAULT_BAUDRATE = 115200            # the wheel's (the owner's config; "fixed by protocol" in its README)
_SLACK_S = 0.005                      # reply-timeout margin over the wire time: a pty, two processes
_POLL_HZ = (50.0, 40.0, 30.0, 20.0)   # multiples of every control rate the bench's paper config uses


def params(section: Mapping[str, Any], path: str = "serial_wheel"):
    from rwdither.drivers.rw4_12 import Rw412Params
    return Rw412Params.from_mapping(section, path)


def driver(p, tach_format, clock, *, threaded: bool = False, transport=None):
    from rwdither.drivers.rw4_12 import Rw412Wheel
    return Rw412Wheel(p, tach_format, clock, threaded=threaded, transport=transport)


def emulated(wheel_params, *, rate_rad_s: float = 0.0):
    from rwdither.sim.rw4_12_device import Rw412WheelDevice
    return Rw412WheelDevice(None, wheel_params, rate_rad_s=rate_rad_s)


def open_pty(wheel_params, *, rate_rad_s: float = 0.0, baudrate: int = 115200, faults=()):
    from rwdither.sim.rw4_12_device import Rw412WheelDevice
    return Rw412WheelDevice.open_pty(wheel_params, baudrate=baudrate, faults=list(faults), rate_rad_s=rate_rad_s)


def link_settings(baudrate: int) -> dict[str, float]:
    """The poll settings a bench needs at ``baudrate``: the longest exchange (WRITE_FILE and its echo)
    plus a margin within the reply timeout, and the poll's three exchanges within one period (the
    fastest of 50, 40, 30, 20 Hz that fits); below that, two exchanges without the current read
    (``torque_per_amp_nm_a: 0``). ValueError naming the rate when not even that fits at 20 Hz."""
    from rwdither.drivers.rw4_12 import Rw412Params, exchange_bytes
    from rwdither.fsw.config import field_default
    d = {name: field_default(Rw412Params, name) for name in ("torque_per_amp_nm_a", "reply_timeout_s", "poll_hz")}
    ex = exchange_bytes(d["torque_per_amp_nm_a"])
    wire_s = max(ex.values()) * 10 / baudrate
    need_s = max(wire_s + _SLACK_S, d["reply_timeout_s"])
    timeout_s = math.ceil(need_s * 1e4) / 1e4
    for n, extra in ((len(ex), {}), (len(ex) - 1, {"torque_per_amp_nm_a": 0.0})):
        for hz in _POLL_HZ:
            if n * timeout_s < 1.0 / hz:
                if hz == d["poll_hz"] and timeout_s == d["reply_timeout_s"] and not extra:
                    return {}
                return {"poll_hz": hz, "reply_timeout_s": timeout_s, **extra}
    raise ValueError(f"{baudrate} baud is too slow for the bench's RW4-12 poll: one exchange takes "
                     f"{wire_s * 1e3:.1f} ms on the wire, and two of them must fit a "
                     f"{1e3 / _POLL_HZ[-1]:.0f} ms period ({_POLL_HZ[-1]:g} Hz, the slowest poll)")
