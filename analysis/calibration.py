"""Torque-sensor calibration, the computation: a tare, and a sign and scale check against the wheel's
own torque balance (pure numpy over the recorded samples). The bench runs it in
``harness.calibration.calibrate``; ``rwdither identify`` runs the same check on a log.

- **Tare**: with the wheel at rest and no motor torque, the sensor's mean reading is its zero
  offset. ``measure_tare`` takes it over ``TARE_S`` seconds (every distinct OK sample, at the
  drive's rate: 100 samples on a 100 Hz CAN bench, 50 on a 50 Hz serial one) with its spread
  (sample standard deviation); ``harness.calibration.TaredSensor`` subtracts it from every later
  reading of any sensor object with ``read_torque()``, so the flight code, the high-rate log and
  the HIL coupling all see the tared torque.
- **Sign and scale**: the reaction torque is the momentum the wheel gives up,
  ``T_r = -J dw/dt``. Over consecutive windows of ``GAIN_WINDOW_S`` the mean sensor reading is
  compared with ``-J (w_end - w_start) / (t_end - t_start)`` of the measured rate (exact for any
  torque history, no differentiation: the windowed momentum balance). The least-squares gain of
  the sensor on the rate's torque must lie in ``SENSOR_GAIN_RANGE`` (within three of its
  standard errors): a reversed sensor reads -1, a sensor scaled wrong its factor.
  ``check_gain`` turns a gain outside the range into one message naming the config key to fix
  (``torque_sensor.scale`` unless the sensor says otherwise through a ``scale_key`` attribute).

A failed check is a ``CalibrationError``: exit status 2 (``ExitCode.BAD_INPUT``), the class of a
bad configuration. The sensor itself works (its frames are valid, it answers on time); the number
that maps its reading to N-m about the wheel axis is wrong, and the fix is that config value (its
sign for a sensor mounted or wired reversed). A device that fails is ``DriverError`` (3); this is
not that.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from rwdither.fsw.errors import ExitCode, RwditherError

#: the sensor's gain against -J dw/dt of the measured rate must lie in this range
SENSOR_GAIN_RANGE = (0.8, 1.25)
#: windows of the momentum balance (s)
GAIN_WINDOW_S = 0.25
#: the tare's length (s) and the fewest samples it accepts
TARE_S = 1.0
TARE_MIN_SAMPLES = 10
#: the wheel counts as at rest during the tare while |w| stays below this (rad/s)
REST_RATE_RAD_S = 0.05
DEFAULT_SCALE_KEY = "torque_sensor.scale"


class CalibrationError(RwditherError, ValueError):
    """A torque sensor whose tare or sign/scale check failed; the message names the key to fix."""

    exit_code = ExitCode.BAD_INPUT


@dataclass(frozen=True)
class Tare:
    """The sensor's zero offset at rest (N-m), its spread (sample standard deviation, N-m), the
    number of samples and the time they span (s)."""

    offset_nm: float
    spread_nm: float
    samples: int
    duration_s: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def text(self) -> str:
        return (f"tare {self.offset_nm * 1e3:+.4f} mN-m, spread {self.spread_nm * 1e3:.4f} mN-m "
                f"({self.samples} samples over {self.duration_s:.3g} s at rest)")


@dataclass(frozen=True)
class GainCheck:
    """The sensor's gain on ``-J dw/dt``, its standard error and the windows it rests on."""

    gain: float
    standard_error: float
    windows: int

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def measure_tare(samples: Sequence[tuple[float, float]], rate_rad_s: Sequence[float] = ()) -> Tare:
    """The tare of ``(t_s, torque_nm)`` samples taken at rest; ``rate_rad_s`` the wheel's rate
    over the same time (checked to be at rest). Raises ``CalibrationError``."""
    w = np.asarray(rate_rad_s, dtype=float)
    if w.size and not np.max(np.abs(w)) < REST_RATE_RAD_S:
        raise CalibrationError(f"torque sensor tare: the wheel is not at rest (|w| up to "
                               f"{float(np.max(np.abs(w))):.3g} rad/s, limit {REST_RATE_RAD_S:g}); "
                               f"stop the wheel before the session")
    if len(samples) < TARE_MIN_SAMPLES:
        raise CalibrationError(f"torque sensor tare: {len(samples)} samples in the tare (at least "
                               f"{TARE_MIN_SAMPLES} needed): the sensor is not streaming")
    t = np.array([s[0] for s in samples], dtype=float)
    x = np.array([s[1] for s in samples], dtype=float)
    if not np.isfinite(x).all():
        raise CalibrationError(f"torque sensor tare: {int(np.sum(~np.isfinite(x)))} of {x.size} samples "
                               f"at rest not OK (overrange or sensor fault): the sensor cannot be tared")
    return Tare(float(np.mean(x)), float(np.std(x, ddof=1)), int(x.size), float(t[-1] - t[0]))


def torque_balance_gain(t_s: Sequence[float], rate_rad_s: Sequence[float], torque_nm: Sequence[float],
                        inertia_kg_m2: float, valid: Sequence[bool] | None = None,
                        window_s: float = GAIN_WINDOW_S, min_rate_change_rad_s: float = 0.0) -> GainCheck | None:
    """The sensor's least-squares gain on the wheel's torque balance ``-J dw/dt``.

    Consecutive windows (at least 3 samples, sharing their end samples) in which every sample is
    ``valid`` (default: finite rate and torque), each lasting at least ``window_s`` and holding a
    rate change of at least ``min_rate_change_rad_s``: per window, the rate's torque
    ``x = -J (w_end - w_start) / (t_end - t_start)`` and the sensor's mean over the window's
    intervals (trapezoid) ``y``; the gain is ``sum(x y) / sum(x x)``. The rate change bound keeps
    the rate's own error (a tach's quantization) small against ``x``: an error in ``x`` would pull
    the gain toward zero. Returns None when fewer than 3 windows are usable or the rate's torque
    is too small against the scatter to tell the gain (``|gain| < 5`` standard errors and a
    standard error above 0.05).
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(rate_rad_s, dtype=float)
    y_all = np.asarray(torque_nm, dtype=float)
    ok = np.isfinite(t) & np.isfinite(w) & np.isfinite(y_all)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    xs, ys = [], []
    i, n = 0, t.size
    while i < n - 2:
        if not ok[i]:
            i += 1
            continue
        j = i + 2                                     # the window's last sample (inclusive)
        while j < n and ok[j] and not (t[j] - t[i] >= window_s and abs(w[j] - w[i]) >= min_rate_change_rad_s):
            j += 1
        if j >= n:
            break
        if not ok[i:j + 1].all():                     # a bad sample inside: start after it
            i = j + 1
            continue
        span = t[j] - t[i]
        if span > 0:
            xs.append(-inertia_kg_m2 * (w[j] - w[i]) / span)
            ys.append(float(np.sum(0.5 * (y_all[i + 1:j + 1] + y_all[i:j]) * np.diff(t[i:j + 1]))) / span)
        i = j
    if len(xs) < 3:
        return None
    x, y = np.array(xs), np.array(ys)
    sxx = float(np.sum(x * x))
    if not sxx > 0:
        return None
    gain = float(np.sum(x * y) / sxx)
    se = float(math.sqrt(np.sum((y - gain * x) ** 2) / max(x.size - 1, 1) / sxx))
    if not abs(gain) > 5.0 * se and not se < 0.05:
        return None
    return GainCheck(gain, se, int(x.size))


def check_gain(g: GainCheck, where: str, inertia_kg_m2: float, scale_key: str = DEFAULT_SCALE_KEY,
               error: type[Exception] = CalibrationError, n_se: float = 3.0) -> GainCheck:
    """``g`` unless its gain lies outside ``SENSOR_GAIN_RANGE`` by more than ``n_se`` standard
    errors; else raise ``error`` with one message naming ``scale_key`` (``where``: what the
    windows covered, e.g. "the record's slide"). A gain below zero that way is a reversed sensor."""
    lo, hi = SENSOR_GAIN_RANGE
    m = n_se * g.standard_error
    seen = (f"the reaction-torque sensor reads {g.gain:+.3g} (+- {g.standard_error:.2g}) x -J dw/dt of "
            f"the measured rate (J = {inertia_kg_m2:g} kg-m^2, {g.windows} windows over {where})")
    if g.gain + m < 0:
        raise error(f"{seen}: its sign is reversed (the sensor must read T_r = -J dw/dt, positive "
                    f"while a wheel at positive rate slows down); fix {scale_key} (negate it)")
    if g.gain + m < lo or g.gain - m > hi:
        raise error(f"{seen}, expected {lo:g}..{hi:g}: its scale is wrong; fix {scale_key} "
                    f"(divide it by {g.gain:.3g}), or the inertia J if that is what is wrong")
    return g
