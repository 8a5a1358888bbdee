"""Trajectory metrics, defined once for simulated and bench runs alike (REQ MET-001..004).

- ``crossing_metrics``: the paper's zero-crossing numbers of a simulated (or hardware-in-the-loop)
  run: crossing time (when the roll wheel reaches zero), stuck time, peak roll error;
- ``stuck_time_s``: the same stuck time on a plain rate series (bench ramps); ``reach_zero_time_s``:
  when a bench ramp first reaches zero (its ``crossing_s``).

Stuck time everywhere: the length of the interval where the 2 s centred moving average of the wheel
rate stays within 0.01 rad/s of zero (``STUCK_BAND_RAD_S``, ``STUCK_WINDOW_S``).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from rwdither.fsw.units import ARCSEC_PER_RAD

if TYPE_CHECKING:
    from rwdither.sim.truth import RunResult

ROLL = 1   # body y axis / wheel index of the roll wheel
STUCK_BAND_RAD_S = 0.01
STUCK_WINDOW_S = 2.0


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centered moving average over n samples (edges use the available samples)."""
    if n <= 1:
        return x.copy()
    c = np.cumsum(np.concatenate([[0.0], x]))
    lo = np.clip(np.arange(len(x)) - n // 2, 0, len(x))
    hi = np.clip(lo + n, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def zero_crossing(t_s, rate_rad_s, window_s: float = STUCK_WINDOW_S,
                  band_rad_s: float = STUCK_BAND_RAD_S) -> dict:
    """The crossing of a rate series through zero: the one definition (REQ MET-001, MET-002).

    ``t_s`` are the start times of equal intervals and ``rate_rad_s`` the mean rate over each (a
    control period of the simulation truth, or a drive tick of a bench record). With ``w`` the
    ``window_s`` centred moving average of the rate:

    - ``stuck_s``: length of the longest contiguous interval where ``|w| < band_rad_s`` (a wheel
      through zero once dwells there once; a bench wheel that rings on its bearing spring before it
      sticks dips into the band briefly first; ``stuck_interval`` gives its ends);
    - ``crossing_t_s``: when the wheel *reaches* zero: the start of the first interval whose mean
      rate is zero or of the opposite sign to the first non-zero one (``reach_zero_time_s``; the
      time the paper's "crosses zero at 620 s" names, and a bench ramp's ``crossing_s``); a series
      that never gets there gives the time of its smallest ``|w|``;
    - ``crossed``: whether ``w`` changed sign at all (a wheel that reaches zero and stays stuck to
      the end of the record has ``crossing_t_s`` but has not crossed).
    """
    t = np.asarray(t_s, dtype=float)
    period = t[1] - t[0] if len(t) > 1 else 1.0
    w = moving_average(np.asarray(rate_rad_s, dtype=float), max(1, int(round(window_s / period))))
    s = np.sign(w)
    idx = np.nonzero((s[:-1] * s[1:] < 0) | ((s[:-1] != 0) & (s[1:] == 0)))[0]
    crossed = len(idx) > 0
    a, b = _longest_run(np.abs(w) < band_rad_s)
    stuck = (b - a + 1) * period if a >= 0 else 0.0
    raw = np.asarray(rate_rad_s, dtype=float)
    nz = np.flatnonzero(raw != 0.0)
    sgn = 1.0 if not nz.size or raw[nz[0]] > 0 else -1.0
    reach = reach_zero_time_s(t, sgn * raw)
    crossing_t = reach if reach is not None else float(t[int(np.argmin(np.abs(w)))])
    return {"crossing_t_s": float(crossing_t), "stuck_s": float(stuck), "crossed": bool(crossed)}


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """First and last index of the longest run of True in ``mask`` ((-1, -1) for none)."""
    a = b = -1
    best, cur = 0, 0
    for k, v in enumerate(mask.tolist()):
        cur = cur + 1 if v else 0
        if cur > best:
            best, a, b = cur, k - cur + 1, k
    return a, b


def stuck_interval(t_s, rate_rad_s, window_s: float = STUCK_WINDOW_S,
                   band_rad_s: float = STUCK_BAND_RAD_S) -> tuple[float, float] | None:
    """``(start, end)`` of the stuck interval of ``zero_crossing`` (its length is ``stuck_s``), None
    when the rate never enters the band."""
    t = np.asarray(t_s, dtype=float)
    period = t[1] - t[0] if len(t) > 1 else 1.0
    w = moving_average(np.asarray(rate_rad_s, dtype=float), max(1, int(round(window_s / period))))
    a, b = _longest_run(np.abs(w) < band_rad_s)
    return (float(t[a]), float(t[b] + period)) if a >= 0 else None


def crossing_metrics(r: RunResult, wheel: int = ROLL, stuck_band_rad_s: float = STUCK_BAND_RAD_S,
                     window_s: float = STUCK_WINDOW_S) -> dict:
    """The paper's zero-crossing metrics for one run (REQ MET-001..003): ``zero_crossing`` of the
    roll wheel's true rate (mean per control period), and ``peak_roll_error_arcsec``, the largest
    |roll error| from 60 s before the crossing (``crossing_t_s``, when the wheel reaches zero) to the end."""
    z = zero_crossing(r.t_s, r.wheel_rate_mean_rad_s[:, wheel], window_s, stuck_band_rad_s)
    k_from = int(np.searchsorted(r.t_s, z["crossing_t_s"] - 60.0))
    peak = float(np.max(r.att_err_max_rad[k_from:, wheel])) if k_from < len(r.t_s) else 0.0
    return {"peak_roll_error_arcsec": peak * ARCSEC_PER_RAD, "stuck_s": z["stuck_s"],
            "crossing_t_s": z["crossing_t_s"], "crossed": z["crossed"]}


def stuck_time_s(t, rate, window_s: float = STUCK_WINDOW_S, band: float = STUCK_BAND_RAD_S) -> float:
    """Stuck time of a bench rate record: ``zero_crossing(...)["stuck_s"]`` (0 for under two samples)."""
    if len(t) < 2:
        return 0.0
    return zero_crossing(t, rate, window_s, band)["stuck_s"]


def reach_zero_time_s(t, rate) -> float | None:
    """First sample time at which the rate, started positive, is at or below zero: when the wheel
    *reached* zero, the crossing time everywhere (``zero_crossing``'s ``crossing_t_s``; it says
    how long the wheel stayed and whether it got through). A bench ramp reports it as
    ``crossing_s``; it is the quantity a bench run and the pure simulation of the same ramp are
    compared on (tests/test_bench.py). None if it never did."""
    idx = np.flatnonzero(np.asarray(rate) <= 0.0)
    return float(np.asarray(t)[idx[0]]) if idx.size else None


#: a decay time is measured only when the record goes on below the threshold after it for at least
#: this long and this fraction of the decay (else the record, not the wheel, ended the ringing)
DECAY_SETTLE_S = 2.0
DECAY_SETTLE_FRACTION = 0.5


def coastdown_metrics(t, w, tr, beta2_nm: float, threshold: float = 0.03) -> dict:
    """Stop time, damped frequency and decay time of a coast-down record (REQ CD-001).

    ``decay_s``: from the stop to the last peak of |T_r| at or above ``threshold`` x beta2, None when
    the record is too short to tell (``decay_reason`` says why): it must go on below the threshold
    after that peak for max(DECAY_SETTLE_S, DECAY_SETTLE_FRACTION x decay), or the last peak seen
    may just be the last one recorded."""
    ks = np.nonzero(w <= 0.0)[0] if w[0] > 0 else np.nonzero(w >= 0.0)[0]
    if len(ks) == 0:
        return {"stop_t_s": None, "damped_freq_rad_s": None, "decay_s": None,
                "decay_reason": "the wheel did not stop within the record"}
    k0 = int(ks[0])
    a = np.abs(tr[k0:])
    pk = np.nonzero((a[1:-1] >= a[:-2]) & (a[1:-1] > a[2:]))[0] + 1
    big = pk[a[pk] >= threshold * beta2_nm]
    decayed = float(t[k0 + big[-1]] - t[k0]) if len(big) else 0.0
    after = float(t[-1] - t[k0]) - decayed
    need = max(DECAY_SETTLE_S, DECAY_SETTLE_FRACTION * decayed)
    reason = None
    decay: float | None = decayed
    if after < need:
        reason = (f"the record ends {after:.2f} s after the last peak above {threshold:.0%} of beta2 "
                  f"({decayed:.2f} s after the stop); telling that it decayed there needs {need:.1f} s of record "
                  "below the threshold after it (a longer --duration)")
        decay = None
    x = tr[k0:]
    zc = np.nonzero(np.sign(x[1:]) * np.sign(x[:-1]) < 0)[0]
    # interpolated zero-crossing times while the ringing is above the threshold
    tz = t[k0 + zc] + (t[1] - t[0]) * x[zc] / (x[zc] - x[zc + 1])
    if len(big):
        tz = tz[tz <= t[k0 + big[-1]]]
    freq = float(math.pi / np.mean(np.diff(tz))) if len(tz) >= 3 else None
    return {"stop_t_s": float(t[k0]), "damped_freq_rad_s": freq, "decay_s": decay, "decay_reason": reason}
