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
    * ``estimate``: the sign of the in-window rate estimate (COMP-009), else as ``command``;
- optionally (``rate_estimator``, COMP-009) unbiased rates for the viscous feed-forward: outside the
  window the centre of the tach's bin (a truncating tach reads half an LSB low on average, and that
  bias flips sign with the wheel: a D*LSB step at every reversal); inside the window, where the tach says
  only ``|w| < 1 LSB``: the ramp the tach showed on its way in is extrapolated from its last two
  count edges, ``w_est = s window (1 - (t - t_edge) / dt_edge)``, clamped to the window (0 when
  no edge interval is known); the viscous feed-forward then uses ``w_est``;
- the dither ``C2 sin(gamma (t - t0))`` inside the window only (COMP-005), zero mean, with
  ``t0`` the cycle time at which the wheel entered the window, so every value is a function of
  logged state (COMP-006). Placement ``fsw``: sampled at the control instant and held; placement
  ``electronics``: the flight code only sends amplitude, frequency and t0 to the drive, which runs
  the generator continuously (COMP-007);
- with ``compensation.adaptive`` (COMP-010, docs/adaptive.md) the coulomb level, the viscous
  coefficient and the offset (at its designed ratio to the coulomb level) come from the in-flight
  estimator instead of the table.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

# The per-cycle NamedTuples built in C (``tuple.__new__`` with every field), not by the generated
# ``__new__``, a Python-level call that costs more than the arithmetic around it.
_tn: Any = tuple.__new__


class CompState(NamedTuple):
    last_tach_sign: int = 0       # +1 / -1 of the last nonzero reading, 0 before any
    last_sign: int = 0            # last sign used for the offset
    in_window: bool = False
    dither_t0_s: float = 0.0
    last_rate_rad_s: float = 0.0  # last decoded reading (edge detection, COMP-009)
    edge_t_s: float = 0.0         # time of the last count change
    edge_dt_s: float = 0.0        # interval between the last two count changes (0: unknown)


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
    rate_est_rad_s: float = 0.0

    @property
    def total_fsw_nm(self) -> float:
        """What the flight code adds to the setpoint itself (electronics dither excluded)."""
        return self.viscous_nm + self.coulomb_nm + self.offset_nm + self.dither_fsw_nm


#: ``compensation.sign_rule`` as the number the cycle's parameter block holds (``comp_params``)
SIGN_RULES = ("command", "last_nonzero", "sign_bit", "estimate")
# the compensation block of a flight instance's parameter list (``comp_params``), at P[q + k]
(CP_WINDOW, CP_RATE_EST, CP_COUL_FF, CP_VISC_FF, CP_OFFSET, CP_DITHER, CP_AMP, CP_FREQ, CP_FSW, CP_SIGN_RULE,
 CP_COULOMB, CP_VISCOUS, CP_OFFSET_NM) = range(13)
N_CP = 13
# the CompState fields of a wheel, at S[o + k]
_LT, _LS, _IW, _T0, _LR, _ET, _EDT = range(7)


def comp_params(p) -> list:
    """The ``CompensationParams`` table as the numbers ``comp_core`` reads (flags as bools, the sign
    rule as its index in ``SIGN_RULES``, the placement as "is fsw")."""
    return [p.window_rad_s, p.rate_estimator, p.coulomb_ff, p.viscous_ff, p.offset, p.dither, p.dither_amplitude_nm,
            p.dither_freq_rad_s, p.dither_placement == "fsw", SIGN_RULES.index(p.sign_rule), p.coulomb_nm,
            p.viscous_nm_s_rad, p.offset_nm]


def _sgn(x: float) -> int:
    return 1 if x > 0 else (-1 if x < 0 else 0)


def compensation_step(state: CompState, p, enabled: bool, rate_meas_rad_s: float, tach_sign_bit: int,
                      request_nm: float, t_s: float, tach_bias_rad_s: float = 0.0,
                      learned: tuple[float, float, float] | None = None) -> tuple[CompState, CompOut]:
    """One cycle for one wheel. ``p`` is a ``CompensationParams`` table; ``request_nm`` the
    controller's motor torque request before compensation; ``tach_bias_rad_s`` how far below the
    true rate a reading lies on average (half an LSB for a truncating tach, 0 when rounding);
    ``learned``: the in-flight estimates (``fsw.control.adaptive``) as (coulomb feed-forward level,
    viscous coefficient, offset C1) in place of the table's ``coulomb_nm``, ``viscous_nm_s_rad`` and
    ``offset_nm`` (COMP-010); the dither, window and sign rule stay the table's.

    The arithmetic is ``comp_core``'s (what the flight cycle runs); this is its form on messages."""
    s = list(state)
    lb2, ld, loff = learned if learned is not None else (0.0, 0.0, 0.0)
    out = comp_core(s, 0, comp_params(p), 0, enabled, rate_meas_rad_s, tach_sign_bit, request_nm, t_s,
                    tach_bias_rad_s, learned is not None, lb2, ld, loff)
    return _tn(CompState, s), _tn(CompOut, out)


def comp_core(S, o, P, q, enabled, rate_meas_rad_s, tach_sign_bit, request_nm, t_s, tach_bias_rad_s, learned,
              learned_coulomb_nm, learned_viscous_nm_s_rad, learned_offset_nm):
    """``compensation_step`` on plain numbers: the wheel's ``CompState`` at ``S[o:o + 7]`` (updated in
    place), the ``comp_params`` block at ``P[q:]``; -> the ``CompOut`` values as a tuple.

    Written in the subset of Python that numba compiles (numbers, indexing, no objects): the
    compiled populations (``rwdither.backends.population``) run this very function."""
    tsign = 1 if rate_meas_rad_s > 0.0 else (-1 if rate_meas_rad_s < 0.0 else 0)
    last_tach = tsign if tsign != 0 else S[o + _LT]
    window = P[q + CP_WINDOW]
    in_window = -window < rate_meas_rad_s < window
    edge_t = S[o + _ET]
    edge_dt = S[o + _EDT]
    last_rate = S[o + _LR]
    if rate_meas_rad_s != last_rate:
        edge_dt = t_s - edge_t if edge_t > 0.0 or last_rate != 0.0 else 0.0
        edge_t = t_s
    S[o + _LT] = last_tach
    S[o + _LR] = rate_meas_rad_s
    S[o + _ET] = edge_t
    S[o + _EDT] = edge_dt
    if not enabled:
        S[o + _IW] = in_window
        return 0.0, 0.0, 0.0, 0.0, in_window, 0, False, 0.0, 0.0, 0.0, rate_meas_rad_s
    rate_est = P[q + CP_RATE_EST]
    rate = rate_meas_rad_s
    est = rate_meas_rad_s
    if rate_est and not in_window and tach_bias_rad_s > 0.0:
        # a truncating tach reads low by half an LSB on average: the bin centre is the unbiased rate
        est = rate_meas_rad_s + tach_bias_rad_s * tsign
        rate = est
    if in_window and rate_est:
        est = 0.0
        if edge_dt > 0.0 and last_tach != 0:
            slope = window / edge_dt          # one reading step (the window) per edge interval
            est = last_tach * (window - (t_s - edge_t) * slope)
        est = max(-window, min(window, est))
        rate = est
    if learned:
        coulomb_nm, viscous_k, offset_nm = learned_coulomb_nm, learned_viscous_nm_s_rad, learned_offset_nm
    else:
        coulomb_nm, viscous_k, offset_nm = P[q + CP_COULOMB], P[q + CP_VISCOUS], P[q + CP_OFFSET_NM]
    viscous = viscous_k * rate if P[q + CP_VISC_FF] else 0.0
    coulomb = 0.0
    offset = 0.0
    dither_fsw = 0.0
    sign = 0
    d_on = False
    was_in = S[o + _IW]
    t0 = S[o + _T0]
    last_sign = S[o + _LS]
    amp = P[q + CP_AMP]
    if not in_window:
        if P[q + CP_COUL_FF]:
            coulomb = coulomb_nm * tsign
        sign = tsign
    else:
        rule = P[q + CP_SIGN_RULE]
        if rule == 3 and rate_est and est != 0.0:                 # estimate
            sign = 1 if est > 0 else (-1 if est < 0 else 0)
        elif rule == 0 or rule == 3:                                # command (and estimate without one)
            sign = 1 if request_nm > 0 else (-1 if request_nm < 0 else 0)
            if sign == 0:
                sign = last_sign
            if sign == 0:
                sign = last_tach
        elif rule == 1:                                             # last_nonzero
            sign = last_tach
        else:                                                       # sign_bit
            sign = -1 if tach_sign_bit else 1
        if P[q + CP_OFFSET]:
            offset = offset_nm * sign
        if P[q + CP_DITHER] and amp > 0.0:
            if not was_in:
                t0 = t_s
            if P[q + CP_FSW]:
                ph = P[q + CP_FREQ] * (t_s - t0)
                # a phase beyond any float (t and t0 of opposite huge signs) has no sine: no dither
                dither_fsw = amp * math.sin(ph) if ph - ph == 0.0 else 0.0
            else:
                d_on = True
    S[o + _LS] = sign if sign != 0 else last_sign
    S[o + _IW] = in_window
    S[o + _T0] = t0
    if d_on:
        return viscous, coulomb, offset, dither_fsw, in_window, sign, d_on, amp, P[q + CP_FREQ], t0, est
    return viscous, coulomb, offset, dither_fsw, in_window, sign, d_on, 0.0, 0.0, 0.0, est
