"""Command limiter (REQ LIM-001..003): the last flight-code stage before a command leaves.

- |torque| <= limit, including the electronics dither's peak: the setpoint is clamped so that
  setpoint + dither amplitude stays inside the limit, and the amplitude itself never exceeds it;
- no torque unless the mode is CONTROL and the wheel's input is valid (failsafe gate);
- non-finite inputs become zero (and count as clamps).
"""
from __future__ import annotations

import math


def limit_torque(torque_nm: float, dither_amplitude_nm: float, limit_nm: float,
                 gate: bool) -> tuple[float, float, bool]:
    """-> (torque, dither amplitude, clamped?) with |torque| + amplitude <= limit."""
    if not gate:
        return 0.0, 0.0, False
    clamped = False
    if not math.isfinite(torque_nm):
        torque_nm, clamped = 0.0, True
    if not math.isfinite(dither_amplitude_nm) or dither_amplitude_nm < 0.0:
        dither_amplitude_nm, clamped = 0.0, True
    if dither_amplitude_nm > limit_nm:
        dither_amplitude_nm, clamped = limit_nm, True
    room = limit_nm - dither_amplitude_nm
    if torque_nm > room:
        torque_nm, clamped = room, True
    elif torque_nm < -room:
        torque_nm, clamped = -room, True
    return torque_nm, dither_amplitude_nm, clamped
