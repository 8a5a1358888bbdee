"""Friction compensation: viscous and coulomb feed-forward, the paper's offset C1 and dither C2.

Pure step function, one wheel (REQ COMP-001..008):

- viscous feed-forward ``D_est * w_meas`` at every rate (COMP-001);
- coulomb feed-forward ``coulomb_nm * sign(w_meas)`` outside the window, where the tach sign is a
  measurement (COMP-002);
- inside the window (``|w_meas| < window_rad_s``; one LSB by default, so with a truncating tach
  only a reading of 0 is inside) the offset ``C1 = offset_nm * s`` (COMP-003), with the sign
  ``s`` from the configured rule (COMP-004):
    * ``command``: the sign of the controller's torque request before compensation (the direction
      the wheel is about to move); when that is exactly zero, the last sign used;
    * ``last_nonzero``: the sign of the last nonzero tach reading (the direction the wheel came from);
    * ``sign_bit``: the tach's direction bit, which a direction-sensing tach keeps at zero magnitude;
- the dither ``C2 sin(gamma (t - t0))`` inside the window only (COMP-005), zero mean, with
  ``t0`` the cycle time at which the wheel entered the window, so every value is a function of
  logged state (COMP-006). Placement ``fsw``: sampled at the control instant and held; placement
  ``electronics``: the flight code only sends amplitude, frequency and t0 to the drive, which runs
  the generator continuously (COMP-007).
"""
from __future__ import annotations

import math
from typing import NamedTuple


class CompState(NamedTuple):
    last_tach_sign: int = 0       # +1 / -1 of the last nonzero reading, 0 before any
    last_sign: int = 0            # last sign used for the offset
    in_window: bool = False
    dither_t0_s: float = 0.0


class CompOut(NamedTuple):
    viscous_nm: float
    coulomb_nm: float
    offset_nm: float
    dither_fsw_nm: float
    in_window: bool
    sign: int
    dither_enabled: bool            # electronics generator on
    dither_amplitude_nm: float
    dither_freq_rad_s: float
    dither_t0_s: float

    @property
    def total_fsw_nm(self) -> float:
        """What the flight code adds to the setpoint itself (electronics dither excluded)."""
        return self.viscous_nm + self.coulomb_nm + self.offset_nm + self.dither_fsw_nm


def _sgn(x: float) -> int:
    return 1 if x > 0 else (-1 if x < 0 else 0)


def compensation_step(state: CompState, p, enabled: bool, rate_meas_rad_s: float, tach_sign_bit: int,
                      request_nm: float, t_s: float) -> tuple[CompState, CompOut]:
    """One cycle for one wheel. ``p`` is a ``CompensationParams`` table; ``request_nm`` the
    controller's motor torque request before compensation."""
    tsign = _sgn(rate_meas_rad_s)
    last_tach = tsign if tsign != 0 else state.last_tach_sign
    in_window = abs(rate_meas_rad_s) < p.window_rad_s
    if not enabled:
        return (CompState(last_tach, state.last_sign, in_window, state.dither_t0_s),
                CompOut(0.0, 0.0, 0.0, 0.0, in_window, 0, False, 0.0, 0.0, 0.0))
    viscous = p.viscous_nm_s_rad * rate_meas_rad_s if p.viscous_ff else 0.0
    coulomb = 0.0
    offset = 0.0
    dither_fsw = 0.0
    sign = 0
    d_on = False
    t0 = state.dither_t0_s
    if not in_window:
        if p.coulomb_ff:
            coulomb = p.coulomb_nm * tsign
        sign = tsign
    else:
        if p.sign_rule == "command":
            sign = _sgn(request_nm) or state.last_sign or last_tach
        elif p.sign_rule == "last_nonzero":
            sign = last_tach
        else:  # sign_bit
            sign = -1 if tach_sign_bit else 1
        if p.offset:
            offset = p.offset_nm * sign
        if p.dither and p.dither_amplitude_nm > 0.0:
            if not state.in_window:
                t0 = t_s
            if p.dither_placement == "fsw":
                dither_fsw = p.dither_amplitude_nm * math.sin(p.dither_freq_rad_s * (t_s - t0))
            else:
                d_on = True
    out = CompOut(viscous, coulomb, offset, dither_fsw, in_window, sign, d_on,
                  p.dither_amplitude_nm if d_on else 0.0, p.dither_freq_rad_s if d_on else 0.0,
                  t0 if d_on else 0.0)
    return CompState(last_tach, sign if sign != 0 else state.last_sign, in_window, t0), out
