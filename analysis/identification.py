"""Friction identification from logged wheel data: Dahl parameters by least squares (ID-001..ID-005).

Model (``sim.wheel``, our sign convention)::

    J dw/dt = T_m - y - D w,    dy/dt = beta1 w u |u|,  u = beta2 - y tanh(k w),  k = 1/(1-alpha)
    T_r = -J dw/dt = y + D w - T_m      (what the reaction-torque sensor measures)

Method:

1. Physics-based start (ID-002). While the wheel slides (``|w|`` well above the tanh width and a
   few tach LSBs) ``y = beta2 sign(w)``, so ``T_r + T_m = beta2 sign(w) + D w``: a linear fit
   of that deceleration torque against rate gives beta2 and D. Without a torque sensor the
   deceleration comes from the differentiated (Savitzky-Golay) tach rate. After the stop the
   bearing is a torsional spring, ``sigma = beta1 beta2^2 = J omega_n^2``; the rest oscillation's
   frequency (FFT peak refined by a damped-sine fit, ``omega_n^2 = omega_d^2 + (D/2J)^2``) gives
   beta1. J always comes from the configuration; it is not fitted.
2. Least squares (``scipy.optimize.least_squares``, trust-region reflective, bounded) on the Dahl
   model: the wheel is simulated with ``sim.wheel.WheelBatch`` from the log's initial state (rate
   ``w0`` fitted as a nuisance parameter, friction at its sliding equilibrium) under the logged
   motor torque (row k's motor torque is held over [t_k, t_k+1)) and the logged electronics dither
   command (evaluated at every RK stage, as the drive does). The finite-difference Jacobian
   simulates the base and every perturbed parameter set as one batch. The local search starts
   from the best point of a coarse (beta1, alpha) grid (one batch simulation) and runs in two
   stages (slide + first seconds of rest, then the whole record): the phase of the rest
   oscillation makes the cost multi-modal in beta1.
3. Residuals (ID-003): reaction torque minus model, over the torque-noise sigma. The rate
   residual is quantization-aware. With a torque sensor, the tach is a consistency constraint:
   the residual is the distance by which the model leaves each reading's quantization bin (zero
   inside), over LSB/sqrt(12); comparing with bin centres would bias the fit wherever the wheel
   lingers in one bin, since quantization errors are then strongly correlated. Without a torque
   sensor the tach carries all the information: a reading ``c > 0`` is compared at the centre of
   its bin with sigma = LSB/sqrt(12) (the spread of a uniform quantization error), a zero reading
   (``|w| < 1 LSB``, 1/2 LSB rounded; its sign bit is the last edge's, not the present sign) by
   its interval distance. An unquantized ``rate_rad_s`` input uses its own noise sigma. Channel
   sigmas start from a second-difference noise estimate and are re-estimated from the residuals
   of a first fit (one reweighting step), so the reduced chi-square is near 1.
4. Uncertainty (ID-004): with a tach and a torque sensor, the covariance of a linearized
   parametric bootstrap (``_bootstrap_cov``: the tach bins bound the estimate over its whole
   spread, which ``J^T J`` at the optimum does not count). Otherwise ``s^2 (J^T J)^-1`` from the
   Jacobian at the optimum, ``s^2`` the residual variance (chi-square per degree of freedom of the
   noise-carrying channel). 1-sigma = sqrt of the diagonal: the *statistical* part of the error
   only (``sigma_stat``: the data's noise and quantization carried through the fit). The model's
   own errors (the drive cycle and torque resolution a bench adds, the integration step, a log's
   sampling) are not in it; where they dominate, on a noise-free emulated bench log, the errors
   are 4-100x ``sigma_stat``. Quantization errors of neighbouring samples are correlated, so
   tach-only sigmas are optimistic (about 2x).
5. Identifiability (ID-005): alpha is only seen while the wheel approaches rest (``|w| < 3/k``)
   and beta1 only in the rest oscillation of the reaction torque. If the data hold no stop (or no
   torque sensor for beta1), or its Jacobian column vanishes, or its relative 1-sigma exceeds 1,
   the parameter is kept at its initial value, the fit is repeated and a note says so.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rwdither.analysis.calibration import check_gain, torque_balance_gain
from rwdither.fsw.config import WheelParams
from rwdither.fsw.errors import ExitCode, RwditherError
from rwdither.fsw.interfaces import TachFormat
from rwdither.fsw.units import RAD_S_PER_RPM as RPM
from rwdither.sim.wheel import WheelBatch

log = logging.getLogger(__name__)

#: fit names -> WheelParams fields
PARAM_FIELDS = {"beta1": "beta1_per_nm_rad", "beta2": "beta2_nm", "D": "viscous_nm_s_rad",
                "alpha": "alpha"}
ALL_PARAMS = ("beta1", "beta2", "D", "alpha")
_LOWER = {"beta1": 1e-6, "beta2": 1e-9, "D": 0.0, "alpha": 0.0, "w0": -np.inf}
_UPPER = {"beta1": np.inf, "beta2": np.inf, "D": np.inf, "alpha": 1.0 - 1e-6, "w0": np.inf}
# the fit works with alpha in the rad/s convention (k = 1/(1 - alpha), alpha >= 0: a tanh width
# of at most 1 rad/s); results are given in the configured convention when it can represent them
SIGMA_STAT_NOTE = ("sigma_stat, the fit's 1-sigma, is the statistical part of the error only (the data's noise and "
                   "quantization through the fit); model errors are not in it (on a noise-free emulated bench log "
                   "the errors are 4-100x sigma_stat)")
_MAX_REL_SIGMA = 1.0       # a fitted value with a larger relative 1-sigma is "not constrained"
                           # (alpha: relative to 1 - alpha, the tanh width it sets)
#: the factor c in k = c / (1 - alpha) (k: tanh(k w), w in rad/s) of each alpha convention
ALPHA_UNIT_SCALE = {"rad_s": 1.0, "rpm": 1.0 / RPM}
_STAGE1_REST_S = 3.0       # stage 1 covers the slide plus this much of the rest
_N_STARTS = 3              # multi-start: stage 1 from this many grid points of distinct beta1


class IdentError(RwditherError, ValueError):
    """Data that cannot identify the requested parameters (message says why)."""

    exit_code = ExitCode.BAD_INPUT


@dataclass
class IdentResult:
    """Outcome of :func:`identify`.

    ``values``: all four parameters (fitted or kept fixed) and the fitted initial rate ``w0``;
    ``sigmas``: statistical 1-sigma (``sigma_stat``, the noise through the fit; model errors not
    included) of each fitted value, ``None`` for a fixed one; ``fitted``: the names
    actually fitted (in ``covariance`` order, ``w0`` last); ``residuals``: per channel, in the
    channel's units (``torque_nm``: measured - model; ``rate_rad_s``: measured bin centre - model,
    zero readings excluded); ``model``: the model's ``rate_rad_s`` and ``reaction_torque_nm`` at the
    samples; ``params``: the identified ``WheelParams``.
    """

    values: dict[str, float]
    sigmas: dict[str, float | None]
    fitted: tuple[str, ...]
    covariance: np.ndarray
    residuals: dict[str, np.ndarray]
    model: dict[str, np.ndarray]
    params: WheelParams
    initial: dict[str, float]
    channel_sigma: dict[str, float | None]     # None: a channel the record does not have
    rate_weighting: str
    notes: list[str] = field(default_factory=list)
    alpha_unit: str = "rpm"
    at_bound: list[str] = field(default_factory=list)
    rms_torque_residual_nm: float | None = None
    rms_rate_residual_rad_s: float | None = None
    nfev: int = 0
    success: bool = False

    def relative_sigma(self, name: str) -> float | None:
        """1-sigma over the value (alpha: over 1 - alpha, the tanh width it sets)."""
        s = self.sigmas.get(name)
        v = 1.0 - self.values[name] if name == "alpha" else self.values[name]
        return None if s is None or v == 0 else abs(s / v)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for n in ALL_PARAMS:
            out[n] = self.values[n]
        for n in ALL_PARAMS:
            out[f"{n}_sigma_stat"] = self.sigmas.get(n)
        for n in ALL_PARAMS:
            out[f"{n}_sigma"] = self.sigmas.get(n)      # the same number, under its earlier name
        out["sigma_stat_note"] = SIGMA_STAT_NOTE
        out["alpha_unit"] = self.alpha_unit
        out["at_bound"] = list(self.at_bound)
        out["w0_rad_s"] = self.values["w0"]
        out["w0_sigma"] = self.sigmas.get("w0")
        out["fitted"] = list(self.fitted)
        out["rms_torque_residual_nm"] = self.rms_torque_residual_nm
        out["rms_rate_residual_rad_s"] = self.rms_rate_residual_rad_s
        out["channel_sigma"] = self.channel_sigma
        out["rate_weighting"] = self.rate_weighting
        out["initial"] = self.initial
        out["notes"] = list(self.notes)
        out["success"] = self.success
        out["nfev"] = self.nfev
        return out


# ------------------------------------------------------------------------------------------
# data preparation
# ------------------------------------------------------------------------------------------

@dataclass
class _Data:
    t: np.ndarray                 # s, relative to the first sample
    tm: np.ndarray                # motor torque held over [t_k, t_k+1), N-m
    tm_at: np.ndarray             # motor torque at the instant of sample k (what the sensor saw), N-m
    dither: np.ndarray | None     # (n, 3): electronics dither amplitude (N-m), frequency (rad/s),
                                  # phase reference (s, relative time) held over [t_k, t_k+1)
    tr: np.ndarray | None         # reaction torque, N-m (NaN = no sample or unknown tm_at)
    w_meas: np.ndarray            # best point estimate of the rate (bin centre for a tach)
    lo: np.ndarray | None         # tach bin bounds (None for a plain rate input)
    hi: np.ndarray | None
    zero: np.ndarray              # reading of zero magnitude (tach) / |w| tiny (rate)
    lsb: float | None
    quantized: bool
    fmt: TachFormat | None = None     # the tach format of a quantized rate

    def bins(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(lo, hi, lsb) of a quantized rate (``quantized`` must be true)."""
        assert self.lo is not None and self.hi is not None and self.lsb is not None, "not a quantized rate"
        return self.lo, self.hi, self.lsb


def alpha_convert(alpha: float, from_unit: str, to_unit: str) -> float:
    """The same tanh scale k = c/(1 - alpha) in another convention (may leave [0, 1))."""
    return 1.0 - (1.0 - alpha) * ALPHA_UNIT_SCALE[to_unit] / ALPHA_UNIT_SCALE[from_unit]


def _noise_sigma(x: np.ndarray) -> float:
    """White-noise sigma from second differences (robust MAD; smooth signals cancel)."""
    x = x[np.isfinite(x)]
    if x.size < 8:
        return float("nan")
    d2 = np.diff(x, 2)
    mad = np.median(np.abs(d2 - np.median(d2)))
    return float(1.4826 * mad / math.sqrt(6.0))


def _tach_bins(counts: np.ndarray, sign: np.ndarray, fmt: TachFormat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Readings (magnitude counts, sign bits) -> the rate bin each stands for, [lo, hi] in rad/s,
    and its centre (the point estimate)."""
    c = np.asarray(counts).astype(float)
    sgn = np.where(np.asarray(sign) == 1, -1.0, 1.0)
    L = fmt.lsb_rad_s
    if fmt.quantization == "round":
        mag_lo, mag_hi = np.maximum(c - 0.5, 0.0) * L, (c + 0.5) * L
        centre = c * L
        centre[c == 0] = 0.25 * L
    else:
        mag_lo, mag_hi = c * L, (c + 1.0) * L
        centre = (c + 0.5) * L
    mag_hi = np.where(c >= fmt.max_counts, np.inf, mag_hi)
    lo = np.where(sgn > 0, mag_lo, -mag_hi)
    hi = np.where(sgn > 0, mag_hi, -mag_lo)
    # a zero magnitude says only |w| < 1 LSB: its sign bit is the direction of the last
    # edge (fsw.interfaces.TachFormat), not the present sign of the rate
    z = c == 0
    lo[z] = -mag_hi[z]
    hi[z] = mag_hi[z]
    return lo, hi, sgn * centre


def _prepare(t_s, rate, reaction_torque_nm, motor_torque_nm, dither=None,
             motor_torque_at_sample_nm=None) -> _Data:
    t = np.asarray(t_s, dtype=float)
    n = t.size
    if t.ndim != 1 or n < 20:
        raise IdentError(f"need at least 20 samples, got {n}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise IdentError("t_s must be finite and strictly increasing")
    t_first = float(t[0])
    t = t - t_first
    if motor_torque_nm is None:
        tm = np.zeros(n)
    else:
        tm = np.asarray(motor_torque_nm, dtype=float)
        if tm.shape != (n,) or not np.all(np.isfinite(tm)):
            raise IdentError("motor_torque_nm must be finite with one value per sample")
    dith = None
    if dither is not None:
        try:
            amp, freq, t0 = (np.asarray(x, dtype=float) for x in dither)
        except (TypeError, ValueError):
            raise IdentError("dither must be (amplitude_nm, freq_rad_s, t0_s) arrays") from None
        if any(x.shape != (n,) or not np.all(np.isfinite(x)) for x in (amp, freq, t0)):
            raise IdentError("dither amplitude, frequency and t0 must be finite with one value per sample")
        if np.any(amp != 0.0):
            on = amp != 0.0
            # the phase reference in the model's time base; irrelevant where the dither is off
            dith = np.column_stack([amp, np.where(on, freq, 0.0), np.where(on, t0 - t_first, 0.0)])
    if motor_torque_at_sample_nm is None:
        tm_at = tm.copy()
    else:
        tm_at = np.asarray(motor_torque_at_sample_nm, dtype=float)
        if tm_at.shape != (n,):
            raise IdentError("motor_torque_at_sample_nm must have one value per sample")
    tr = None
    if reaction_torque_nm is not None:
        tr = np.asarray(reaction_torque_nm, dtype=float)
        if tr.shape != (n,):
            raise IdentError("reaction_torque_nm must have one value per sample")
        tr = np.where(np.isfinite(tm_at), tr, np.nan)
        if np.isfinite(tr).sum() < 10:
            tr = None
    tm_at = np.where(np.isfinite(tm_at), tm_at, tm)
    if isinstance(rate, tuple):
        counts, sign, fmt = rate
        if not isinstance(fmt, TachFormat):
            raise IdentError("tach input must be (counts, sign, TachFormat)")
        c = np.asarray(counts)
        s = np.asarray(sign)
        if c.shape != (n,) or s.shape != (n,):
            raise IdentError("tach counts and sign must have one value per sample")
        if np.any(c < 0) or np.any(c > fmt.max_counts) or np.any((s != 0) & (s != 1)):
            raise IdentError(f"tach counts outside 0..{fmt.max_counts} or sign not 0/1")
        lo, hi, centre = _tach_bins(c, s, fmt)
        return _Data(t, tm, tm_at, dith, tr, centre, lo, hi, c == 0, fmt.lsb_rad_s, True, fmt)
    w = np.asarray(rate, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)):
        raise IdentError("rate_rad_s must be finite with one value per sample")
    return _Data(t, tm, tm_at, dith, tr, w, None, None, np.zeros(n, bool), None, False)


# ------------------------------------------------------------------------------------------
# physics-based initial guess (ID-002)
# ------------------------------------------------------------------------------------------

def _decel_torque(d: _Data, J: float) -> np.ndarray:
    """y + D w at each sample: from the torque sensor when there is one, else from the tach."""
    if d.tr is not None:
        return d.tr + d.tm_at
    dt = float(np.median(np.diff(d.t)))
    win = max(5, int(round(0.5 / dt)) | 1)
    win = min(win, (d.t.size // 2) * 2 - 1)
    from scipy.signal import savgol_filter  # imported on use: keeps `rwdither` start-up fast
    dw = savgol_filter(d.w_meas, win, 2, deriv=1, delta=dt)
    return d.tm - J * dw


def _rest_frequency(d: _Data, i_stop: int) -> tuple[float, float] | None:
    """Damped frequency (rad/s) and decay rate (1/s) of the reaction torque after the stop."""
    if d.tr is None:
        return None
    t = d.t[i_stop:]
    x = d.tr[i_stop:]
    ok = np.isfinite(x)
    t, x = t[ok], x[ok]
    if t.size < 64 or t[-1] - t[0] < 2.0:
        return None
    dt = float(np.median(np.diff(t)))
    seg = x[: int(min(t.size, 15.0 / dt))] - np.mean(x)
    nfft = 16 * (1 << int(math.ceil(math.log2(seg.size))))
    spec = np.abs(np.fft.rfft(seg * np.hanning(seg.size), nfft))
    freqs = 2 * math.pi * np.fft.rfftfreq(nfft, dt)
    band = freqs > 2 * math.pi * 2.0 / (seg.size * dt)
    if not band.any():
        return None
    k = int(np.argmax(np.where(band, spec, 0.0)))
    wd0 = float(freqs[k])
    noise = _noise_sigma(x)
    if not spec[k] > 0 or not wd0 > 0:
        return None
    # refine with a damped sine over the first seconds, where the oscillation is above the noise
    tt = t[: int(min(t.size, 6.0 / dt))] - t[0]
    xx = x[: tt.size]
    a0 = float(np.max(np.abs(xx - np.mean(xx))))
    if noise == noise and a0 < 4 * noise:
        return None

    def f(p):
        a, b, lam, wd, c = p
        return np.exp(-lam * tt) * (a * np.cos(wd * tt) + b * np.sin(wd * tt)) + c - xx

    try:
        from scipy.optimize import least_squares
        r = least_squares(f, [a0, 0.0, 0.1, wd0, 0.0], x_scale=[a0, a0, 0.1, wd0, a0])
        wd, lam = float(r.x[3]), float(r.x[2])
        if r.success and 0.5 * wd0 < wd < 2.0 * wd0:
            return wd, max(lam, 0.0)
    except (ValueError, np.linalg.LinAlgError):
        pass
    return wd0, 0.0


def start_values(p0: WheelParams) -> dict[str, float]:
    """The config's parameters, alpha in the rad/s convention the fit works in."""
    out = {n: float(getattr(p0, PARAM_FIELDS[n])) for n in ALL_PARAMS}
    out["alpha"] = alpha_convert(out["alpha"], p0.signum_rate_unit, "rad_s")
    return out


def _slide_rate(d: _Data, p0: WheelParams) -> float:
    """|w| above which the wheel slides (three tanh widths, and five tach LSB)."""
    return max(3.0 / p0.signum_scale, 5.0 * d.lsb if d.lsb else 0.0)


def check_torque_sensor(d: _Data, p0: WheelParams) -> float | None:
    """The reaction-torque sensor's gain against the tach's own torque balance T_r = -J dw/dt.

    The bench's check (``analysis.calibration``, the same code): over windows where the wheel
    slides (the tach resolves the deceleration there), the least-squares gain of the sensor's
    mean torque on ``-J dw/dt`` of the rate must lie in ``SENSOR_GAIN_RANGE`` of
    ``analysis.calibration`` (within three standard errors): a reversed sensor gives -1, a wrong
    scale factor its ratio. Raises ``IdentError`` (naming
    ``torque_sensor.scale``) outside the range; returns the gain, or None when the tach torque
    is too small against its own scatter to tell (no check possible).
    """
    if d.tr is None:
        return None
    m = np.abs(d.w_meas) > _slide_rate(d, p0)
    if d.quantized:
        m &= d.bins()[1] < np.inf
    # windows of at least 3 tach LSB of rate change: the quantization error of the two end
    # readings (LSB/sqrt(6)) stays under 14 % of each window's rate change, which would pull
    # the gain toward zero by its square (2 %)
    dw = 3.0 * d.bins()[2] if d.quantized else 10.0 * max(_noise_sigma(d.w_meas), 0.0)
    g = torque_balance_gain(d.t, d.w_meas, d.tr, p0.inertia_kg_m2, m, min_rate_change_rad_s=dw)
    if g is None:
        return None
    check_gain(g, "the record's slide", p0.inertia_kg_m2, error=IdentError)
    return g.gain


def initial_guess(d: _Data, p0: WheelParams, notes: list[str]) -> tuple[dict[str, float], int | None]:
    """Physics-based start values (beta2, D from the slide; beta1 from the rest frequency)."""
    J = p0.inertia_kg_m2
    guess = start_values(p0)
    k = p0.signum_scale
    w_slide = _slide_rate(d, p0)
    f = _decel_torque(d, J)
    w = d.w_meas
    m = (np.abs(w) > w_slide) & np.isfinite(f)
    if d.quantized:
        m &= d.bins()[1] < np.inf
    # the stop: first sample the rate reading reaches zero / changes sign
    zero_like = d.zero | (np.abs(w) < (d.lsb or 0.0)) | (np.sign(w) != np.sign(w[0]))
    if not d.quantized:
        zero_like |= np.abs(w) < min(0.5 / k, 0.01)
    i_stop = int(np.argmax(zero_like)) if zero_like.any() else None
    if m.sum() >= 10:
        sw = np.sign(w[m])
        if np.ptp(np.abs(w[m])) > 2 * w_slide:
            A = np.column_stack([sw, w[m]])
            (b2, D), *_ = np.linalg.lstsq(A, f[m], rcond=None)
            if b2 > 0:
                guess["beta2"] = float(b2)
            if D >= 0:
                guess["D"] = float(D)
        else:
            b2 = float(np.mean(f[m] * sw - guess["D"] * np.abs(w[m])))
            if b2 > 0:
                guess["beta2"] = b2
            notes.append("rate span at speed too small for a D start value; D starts from the config")
    else:
        notes.append("too few samples at speed for a slide fit; beta2 and D start from the config")
    if i_stop is not None:
        # the rest oscillation starts once the slide has ended: a few tanh widths later
        decel = max(abs(f[max(i_stop - 1, 0)]) / J, 1e-6)
        t_settle = d.t[i_stop] + (d.lsb or 0.0) / decel + 0.2
        i_rest = int(np.searchsorted(d.t, t_settle))
        fr = _rest_frequency(d, i_rest) if i_rest < d.t.size else None
        if fr is not None:
            wd, _ = fr
            zeta = guess["D"] / (2 * J)
            sigma = J * (wd * wd + zeta * zeta)
            guess["beta1"] = sigma / guess["beta2"] ** 2
    return guess, i_stop


# ------------------------------------------------------------------------------------------
# model evaluation
# ------------------------------------------------------------------------------------------

class _Model:
    """Simulates the wheel at the log's samples for many parameter sets at once."""

    def __init__(self, d: _Data, p0: WheelParams, dt_max_s: float) -> None:
        self.d = d
        self.p0 = p0
        steps = np.diff(d.t)
        T = float(np.median(steps))
        self.uniform = bool(np.all(np.abs(steps - T) <= 1e-6 * T))
        self.T = T
        self.dt = T / math.ceil(T / dt_max_s - 1e-9) if self.uniform else None
        self.dt_max = dt_max_s
        # runs of constant motor torque (and electronics dither command) over the intervals [k, k+1)
        u = d.tm[:-1, None] if d.dither is None else np.column_stack([d.tm, d.dither])[:-1]
        brk = np.flatnonzero(np.any(np.diff(u, axis=0) != 0, axis=1)) + 1
        self.segments = list(zip(np.r_[0, brk], np.r_[brk, u.shape[0]], strict=False))

    def _dither(self, k: int) -> tuple[float, float, float]:
        if self.d.dither is None:
            return 0.0, 0.0, 0.0
        a, g, t0 = self.d.dither[k]
        return float(a), float(g), float(t0)

    def params(self, vals: dict[str, float]) -> WheelParams:
        """Wheel table of fit values (alpha in the rad/s convention)."""
        return dataclasses.replace(self.p0, signum_rate_unit="rad_s",
                                   **{PARAM_FIELDS[n]: float(vals[n]) for n in ALL_PARAMS})

    def simulate(self, plist: list[WheelParams], w0: np.ndarray, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
        """(rate, friction) arrays of shape (n_samples, n_sets)."""
        d = self.d
        n = len(plist)
        W = np.empty((n_samples, n))
        Y = np.empty((n_samples, n))
        dt0 = self.dt if self.uniform else min(self.dt_max, float(np.min(np.diff(d.t))))
        b = WheelBatch(plist, None, w0, dt_s=dt0)
        W[0] = b.w
        Y[0] = b.y
        if self.uniform:
            for k0, k1 in self.segments:
                if k0 >= n_samples - 1:
                    break
                k1 = min(k1, n_samples - 1)
                a, g, t0 = self._dither(k0)
                rec = b.run((k1 - k0) * self.T, d.tm[k0], a, g, 0.0, t0, record_every_s=self.T)
                W[k0 + 1:k1 + 1] = rec["rate_rad_s"]
                Y[k0 + 1:k1 + 1] = rec["friction_nm"]
        else:
            for k in range(n_samples - 1):
                h = d.t[k + 1] - d.t[k]
                b.dt_s = h / math.ceil(h / self.dt_max - 1e-9)
                b.t_s = d.t[k]
                a, g, t0 = self._dither(k)
                rec = b.run(h, d.tm[k], a, g, 0.0, t0, record_every_s=h)
                W[k + 1] = rec["rate_rad_s"][-1]
                Y[k + 1] = rec["friction_nm"][-1]
        return W, Y

    def simulate_points(self, names: Sequence[str], X: np.ndarray, fixed: dict[str, float],
                        n_samples: int) -> tuple[list[WheelParams], np.ndarray, np.ndarray]:
        """``simulate`` at fit points ``X`` (n_sets, len(names), the others ``fixed``, ``w0``
        among the names) -> (wheel tables, rate, friction)."""
        plist = []
        w0 = np.empty(X.shape[0])
        for i, x in enumerate(X):
            vals = dict(fixed)
            vals.update(zip(names, x, strict=False))
            plist.append(self.params(vals))
            w0[i] = vals["w0"]
        W, Y = self.simulate(plist, w0, n_samples)
        return plist, W, Y

    def torque(self, plist: list[WheelParams], W: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Model reaction torque T_r = y + D w - T_m at the samples, T_m the motor torque at the
        sample instant (``tm_at``, clamped as the drive does)."""
        n = W.shape[0]
        D = np.array([p.viscous_nm_s_rad for p in plist])
        tmax = np.array([p.motor_torque_limit_nm for p in plist])
        tm = np.clip(self.d.tm_at[:n, None], -tmax, tmax)
        return Y + D * W - tm


# ------------------------------------------------------------------------------------------
# the fit
# ------------------------------------------------------------------------------------------

def scale_of(names: Sequence[str], x: np.ndarray, lsb: float | None = None) -> np.ndarray:
    """Typical magnitude of each fitted quantity (finite-difference steps, x_scale)."""
    out = np.array([max(abs(v), 1e-3) if n != "alpha" else max(0.5 * (1.0 - v), 1e-6)
                    for n, v in zip(names, x, strict=False)])
    if "w0" in names:
        out[list(names).index("w0")] = max(lsb or 0.0, 1e-3)
    return out


def _batch_residuals(model: _Model, names: Sequence[str], fixed: dict[str, float], n_samples: int,
                     sig_t: float, sig_w: float):
    """A function X (n_sets, len(names)) -> weighted residuals (n_sets, m), one batch simulation."""
    d = model.d
    tr = d.tr[:n_samples] if d.tr is not None else None
    tr_ok = np.isfinite(tr) if tr is not None else None
    lo = d.bins()[0][:n_samples] if d.quantized else None
    hi = d.bins()[1][:n_samples] if d.quantized else None
    nz = ~d.zero[:n_samples]
    wm = d.w_meas[:n_samples]

    def batch(X: np.ndarray) -> np.ndarray:
        plist, W, Y = model.simulate_points(names, X, fixed, n_samples)
        parts = []
        if tr is not None:
            T = model.torque(plist, W, Y)
            parts.append(((T - tr[:, None]) / sig_t)[tr_ok])
        if lo is not None and hi is not None:
            # interval distance (zero inside the reading's quantization bin); without a torque
            # sensor, nonzero readings are compared at their bin centre instead
            r = W - np.clip(W, lo[:, None], hi[:, None])
            if tr is None:
                r = np.where(nz[:, None], W - wm[:, None], r)
            parts.append(r / sig_w)
        else:
            parts.append((W - wm[:, None]) / sig_w)
        return np.concatenate(parts, axis=0).T

    batch.n_torque = int(tr_ok.sum()) if tr_ok is not None else 0  # type: ignore[attr-defined]
    return batch


def _grid_start(model: _Model, names: list[str], x0: np.ndarray, fixed: dict[str, float],
                n_samples: int, sig_t: float, sig_w: float, beta1_config: float,
                beta1_from_rest: bool = False, n_best: int = 1) -> list[np.ndarray]:
    """Best of a coarse grid over beta1 and alpha (one batch simulation) as the LS start.

    The rest oscillation's phase makes the cost multi-modal in beta1 (and, through the stop
    time, in alpha); a grid around the physics-based start puts the local search in the right
    basin. beta2, D and w0 are well determined by the slide and stay at their start values.
    beta1 spans 0.75..1.33 times its rest-frequency estimate when there is one (that estimate
    is within ~10 %), else 0.3..3 times its configured value. Returns the ``n_best`` lowest-cost
    points of distinct beta1 (more than 10 % apart): the starts of a multi-start search.
    """
    axes = []
    for j, n in enumerate(names):
        if n == "beta1":
            if beta1_from_rest:
                axes.append(x0[j] * np.geomspace(0.75, 1.0 / 0.75, 9))
            else:
                axes.append(beta1_config * np.geomspace(0.3, 3.0, 25))
        elif n == "alpha":
            # tanh widths 1 - alpha (rad/s convention) from 0.5 rad/s down to 0.3 mrad/s
            one_minus = np.r_[1.0 - x0[j], np.geomspace(0.5, 3e-4, 12)]
            axes.append(np.clip(1.0 - one_minus, 0.0, _UPPER["alpha"]))
        else:
            axes.append(np.array([x0[j]]))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(names))
    if grid.shape[0] == 1:
        return [x0]
    grid = np.vstack([x0, grid])
    batch = _batch_residuals(model, names, fixed, n_samples, sig_t, sig_w)
    cost = np.sum(batch(grid) ** 2, axis=1)
    order = np.argsort(cost)
    if "beta1" not in names:
        return [grid[int(order[0])]]
    jb = names.index("beta1")
    out: list[np.ndarray] = []
    for i in order:
        b = grid[i, jb]
        if all(abs(b / o[jb] - 1.0) > 0.1 for o in out):
            out.append(grid[i])
        if len(out) >= n_best:
            break
    return out


def _bound_hits(names: Sequence[str], res) -> dict[str, str]:
    """Fitted parameters the optimum pins at a bound ('lower'/'upper'): the data want them beyond
    the physical range, so the covariance says nothing about them."""
    out = {}
    x = np.asarray(res.x)
    sc = scale_of(names, x)
    am = getattr(res, "active_mask", np.zeros(x.size, int))
    for j, n in enumerate(names):
        lo, hi = _LOWER[n], _UPPER[n]
        if am[j] < 0 or (np.isfinite(lo) and x[j] - lo <= 1e-6 * sc[j]):
            out[n] = "lower"
        elif am[j] > 0 or (np.isfinite(hi) and hi - x[j] <= 1e-6 * sc[j]):
            out[n] = "upper"
    return out


def _fd_steps(names: Sequence[str], x: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Finite-difference points: ``x`` and ``x + h_j e_j``, ``h = 1e-6 scale`` (a step backwards
    where a forward one would leave the bounds) -> (points, signed steps)."""
    h = 1e-6 * scale
    X = np.vstack([x] + [x + h[j] * np.eye(x.size)[j] for j in range(x.size)])
    back = X[1:].diagonal() > np.array([_UPPER[n] for n in names])
    for j in np.flatnonzero(back):
        X[1 + j, j] = x[j] - h[j]
    return X, np.where(back, -h, h)


#: replicates of the bootstrap: the 1-sigma it gives is good to ~1/sqrt(2 x 400), 3.5 %
_BOOT_REPLICATES = 400
_BOOT_SEED = 1993


def _bootstrap_cov(model: _Model, names: list[str], x: np.ndarray, fixed: dict[str, float],
                   sig_w: float, s2: float, jac_torque: np.ndarray,
                   replicates: int = _BOOT_REPLICATES) -> np.ndarray | None:
    """Covariance of the fitted values by a linearized parametric bootstrap (tach and torque
    sensor): the records the fitted wheel would give, with fresh torque noise of the fitted
    variance, are refitted on the model linearized at the optimum.

    Why: with a torque sensor the tach residual is the distance outside each reading's bin,
    zero inside. The estimate is the torque fit held inside the bins; its spread is that of the
    torque-only fit cut down where the bins bite, which ``J^T J`` at the optimum (only the rows the
    model leaves a bin in) under-counts (docs/telemetry_log.md, "Coverage of the stated
    intervals"). Each replicate solves the same weighted problem as the fit, torque rows plus
    bin-distance rows, by an active-set Gauss-Newton (the problem is a convex piecewise quadratic
    once linearized). Deterministic: a fixed seed. ``None`` if a replicate's normal equations are
    singular."""
    d = model.d
    assert d.fmt is not None and d.lo is not None
    n = d.t.size
    X, h = _fd_steps(names, x, scale_of(names, x, d.lsb))
    _, W, _ = model.simulate_points(names, X, fixed, n)
    W0 = W[:, 0]
    Aw = (W[:, 1:] - W0[:, None]) / h / sig_w            # weighted rate sensitivity, every row
    enc = [d.fmt.encode(float(v)) for v in W0]           # what the fitted wheel's tach would read
    lo, hi, _ = _tach_bins(np.array([c for c, _ in enc]), np.array([b for _, b in enc]), d.fmt)
    r0, lo, hi = W0 / sig_w, lo / sig_w, hi / sig_w
    At = jac_torque
    Ht = At.T @ At
    rng = np.random.default_rng(_BOOT_SEED)
    out = np.empty((replicates, x.size))
    try:
        # only rows near a bin edge can bite: those within 8 torque-only sigmas of the model's
        # rate (the rest are checked after each solve, and a replicate they bite is redone whole)
        sd = np.sqrt(s2 * np.sum((Aw @ np.linalg.inv(Ht)) * Aw, axis=1))
        near = (r0 - lo < 8.0 * sd) | (hi - r0 < 8.0 * sd)
        far = ~near
        sub = (Aw[near], r0[near], lo[near], hi[near])
        Aw_far, r0_far, lo_far, hi_far = Aw[far], r0[far], lo[far], hi[far]
        # in blocks of replicates: a long record's noise draws never all sit in memory at once
        block = max(1, min(replicates, 4_000_000 // max(At.shape[0], 1)))
        for b0 in range(0, replicates, block):
            G = rng.normal(0.0, math.sqrt(s2), (min(block, replicates - b0), At.shape[0])) @ At  # A_t^T e
            for k, g in enumerate(G):
                out[b0 + k] = _boot_solve(Ht, g, *sub)
            pred = r0_far + out[b0:b0 + len(G)] @ Aw_far.T
            for kf in np.flatnonzero(np.any((pred < lo_far) | (pred > hi_far), axis=1)):
                out[b0 + kf] = _boot_solve(Ht, G[kf], Aw, r0, lo, hi)     # a far row bites: all rows
    except np.linalg.LinAlgError:
        return None
    return np.atleast_2d(np.cov(out, rowvar=False))


def _boot_solve(Ht: np.ndarray, g: np.ndarray, Aw: np.ndarray, r0: np.ndarray, lo: np.ndarray,
                hi: np.ndarray) -> np.ndarray:
    """One bootstrap replicate: min |A_t d - e|^2 + sum of squared bin distances of r0 + Aw d, by
    active-set Gauss-Newton (exact once the set of rows outside their bins stops changing)."""
    delta = np.linalg.solve(Ht, g)
    act = np.zeros(r0.size, bool)
    for _ in range(30):
        pred = r0 + Aw @ delta
        new = (pred < lo) | (pred > hi)
        if np.array_equal(new, act):
            break
        act = new
        A = Aw[act]
        edge = np.clip(pred[act], lo[act], hi[act])
        delta = np.linalg.solve(Ht + A.T @ A, g + A.T @ (edge - r0[act]))
    return delta


def _fit(model: _Model, names: list[str], x0: np.ndarray, fixed: dict[str, float], n_samples: int,
         sig_t: float, sig_w: float) -> tuple[Any, Any]:
    d = model.d
    batch = _batch_residuals(model, names, fixed, n_samples, sig_t, sig_w)
    scale = scale_of(names, x0, d.lsb)

    def fun(x):
        return batch(x[None, :])[0]

    def jac(x):
        X, h = _fd_steps(names, x, scale)
        R = batch(X)
        return ((R[1:] - R[0]) / h[:, None]).T

    lb = [_LOWER[n] for n in names]
    ub = [_UPPER[n] for n in names]
    x0c = np.clip(x0, np.array(lb) + 1e-12 * scale, np.array(ub) - 1e-12 * scale)
    from scipy.optimize import least_squares
    res = least_squares(fun, x0c, jac=jac, bounds=(lb, ub), x_scale=scale, method="trf",
                        xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=200)

    def channels(x):
        r = fun(x)
        nt = batch.n_torque
        return r[:nt] * sig_t, r[nt:] * sig_w

    channels.n_torque = batch.n_torque  # type: ignore[attr-defined]

    return res, channels


#: a stop is a coast into rest (alpha identifiable) while |motor torque| + dither amplitude stays
#: below this fraction of beta2 around it
_COAST_TORQUE_FRACTION = 0.05
_STOP_WINDOW_S = 2.0


def _refuse_unsupported(d: _Data, p0: WheelParams, fit: Sequence[str], i_stop: int | None) -> None:
    """Raise ``IdentError`` where the record cannot support a requested parameter."""
    w_slide = _slide_rate(d, p0)
    at_speed = np.abs(d.w_meas) > w_slide
    if d.quantized:
        at_speed &= d.bins()[1] < np.inf
    if ("beta2" in fit or "D" in fit) and at_speed.sum() < 10:
        raise IdentError(f"the wheel never slides: {int(at_speed.sum())} of {d.t.size} samples have "
                         f"|w| > {w_slide:.3g} rad/s (3 tanh widths, 5 tach LSB); beta2 and D need a "
                         f"record at speed (a coast-down)")
    if "D" in fit:
        span = float(np.ptp(np.abs(d.w_meas[at_speed])))
        if span < 2.0 * w_slide or span < 1.0:
            raise IdentError(f"the rate at speed spans only {span:.3g} rad/s: D cannot be told from "
                             f"beta2 (D w changes by D x span); fit --fit beta2 with D from the config, "
                             f"or use a record over a wider speed range (a coast-down)")
    if "alpha" in fit and i_stop is not None:
        near = np.abs(d.t - d.t[i_stop]) <= _STOP_WINDOW_S
        drive = np.abs(d.tm[near])
        if d.dither is not None:
            drive = drive + np.abs(d.dither[near, 0])
        peak = float(np.max(drive)) if drive.size else 0.0
        if peak > _COAST_TORQUE_FRACTION * p0.beta2_nm:
            raise IdentError(f"the motor drives the wheel through zero (|motor torque| + dither up "
                             f"to {peak:.3g} N-m within {_STOP_WINDOW_S:g} s of the crossing at "
                             f"t = {d.t[i_stop]:.3g} s): alpha shapes a free coast into rest, which "
                             f"this record does not hold; fit without it (--fit beta2,D)")


def identify(t_s: Sequence[float], rate: Any, reaction_torque_nm: Sequence[float] | None,
             motor_torque_nm: Sequence[float] | None, wheel_params_initial: WheelParams,
             fit: Sequence[str] = ALL_PARAMS, *, dither: Any = None,
             motor_torque_at_sample_nm: Sequence[float] | None = None,
             dt_max_s: float = 2.5e-3) -> IdentResult:
    """Identify Dahl friction parameters of one wheel from a logged record (ID-001).

    ``t_s`` sample times (s, strictly increasing); ``rate`` either the measured rate (rad/s array)
    or a tuple ``(tach_counts, tach_sign, TachFormat)``; ``reaction_torque_nm`` the torque sensor
    (N-m, NaN where missing) or None; ``motor_torque_nm`` the motor torque held from each sample
    to the next (N-m) or None (= 0, a coast-down); ``wheel_params_initial`` gives J (never fitted),
    the model form and the start/fixed values; ``fit`` a subset of ``beta1, beta2, D, alpha``.
    ``dither``: the drive electronics' dither command held from each sample to the next, a tuple
    ``(amplitude_nm, freq_rad_s, t0_s)`` of arrays (``t0_s`` in the time base of ``t_s``), applied
    as ``amplitude sin(freq (t - t0))`` at every integration stage, as the drive does; None = none.
    ``motor_torque_at_sample_nm``: the motor torque at the instant each reaction-torque sample was
    taken (default: ``motor_torque_nm``; NaN = unknown, that torque sample is not used), for
    sensors sampled before the cycle's new command acts.
    ``dt_max_s`` bounds the RK4 step of the simulation. Raises ``IdentError`` for unusable data.
    """
    p0 = wheel_params_initial
    if p0.friction_model not in ("dahl", "dahl_literal"):
        raise IdentError(f"friction model {p0.friction_model!r}: identification needs a Dahl model")
    fit = list(dict.fromkeys(fit))
    for n in fit:
        if n not in PARAM_FIELDS:
            raise IdentError(f"unknown parameter {n!r} (choose from {', '.join(ALL_PARAMS)})")
    d = _prepare(t_s, rate, reaction_torque_nm, motor_torque_nm, dither, motor_torque_at_sample_nm)
    notes: list[str] = []
    check_torque_sensor(d, p0)
    guess, i_stop = initial_guess(d, p0, notes)
    _refuse_unsupported(d, p0, fit, i_stop)
    # ID-005: what the data can constrain
    k = p0.signum_scale
    approaches_rest = i_stop is not None
    if "alpha" in fit and not approaches_rest:
        fit.remove("alpha")
        notes.append("alpha: the data hold no stop (the rate never nears zero); alpha kept fixed")
    if "beta1" in fit and (not approaches_rest or d.tr is None):
        fit.remove("beta1")
        why = "no torque sensor" if d.tr is None else "the data hold no stop"
        notes.append(f"beta1: {why}, so no rest oscillation to see; beta1 kept fixed")
    cfg_vals = start_values(p0)
    for n in ALL_PARAMS:
        if n not in fit:
            guess[n] = cfg_vals[n]
    w0_guess = float(d.w_meas[0])
    if d.tr is not None and guess["D"] > 0 and abs(w0_guess) > 3.0 / k:
        # the torque sensor pins the first rate better than one quantized reading
        w_tr = (d.tr[0] + d.tm_at[0] - guess["beta2"] * math.copysign(1.0, w0_guess)) / guess["D"]
        if d.quantized and d.bins()[0][0] <= w_tr <= d.bins()[1][0]:
            w0_guess = float(w_tr)
    initial = dict(guess, w0=w0_guess)

    # channel sigmas: second-difference noise estimates, floored to keep weights finite
    sig_t = 1.0
    if d.tr is not None:
        s = _noise_sigma(d.tr)
        sig_t = s if s > 0 else 1e-6 * float(np.nanmax(np.abs(d.tr)) or 1.0)
    if d.quantized:
        sig_w = d.bins()[2] / math.sqrt(12.0)
        if d.tr is not None:
            rate_weighting = ("tach interval: distance of the model outside each reading's "
                              "quantization bin, over LSB/sqrt(12) (the torque sensor carries the noise)")
        else:
            rate_weighting = ("tach bin centre, sigma = LSB/sqrt(12); zero readings: distance "
                              "outside |w| < 1 LSB")
    else:
        s = _noise_sigma(d.w_meas)
        sig_w = s if s > 0 else 1e-6 * max(float(np.max(np.abs(d.w_meas))), 1e-3)
        rate_weighting = "rate samples, sigma from second differences"
    model = _Model(d, p0, dt_max_s)
    n_all = d.t.size
    vals = dict(initial)
    res = None
    nfev = 0
    for attempt in range(3):
        names = fit + ["w0"]
        fixed = {n: vals[n] for n in ALL_PARAMS if n not in fit}
        x = np.array([vals[n] for n in names])
        stages = []
        if i_stop is not None and "beta1" in fit:
            n1 = int(np.searchsorted(d.t, d.t[i_stop] + _STAGE1_REST_S))
            if n1 < n_all - 10:
                stages.append(n1)
        stages.append(n_all)
        starts = [x]
        if attempt == 0:
            starts = _grid_start(model, names, x, fixed, stages[0], sig_t, sig_w, p0.beta1_per_nm_rad,
                                 beta1_from_rest=guess["beta1"] != cfg_vals["beta1"],
                                 n_best=_N_STARTS)
        # multi-start: the first stage from each start (distinct beta1 basins), the best goes on
        best = None
        for x_s in starts:
            r1, ch1 = _fit(model, names, x_s, fixed, stages[0], sig_t, sig_w)
            nfev += int(r1.nfev)
            if best is None or r1.cost < best[0].cost:
                best = (r1, ch1)
        assert best is not None, "no start"        # _grid_start gives at least one
        res, channels = best
        x = res.x
        for n_s in stages[1:]:
            res, channels = _fit(model, names, x, fixed, n_s, sig_t, sig_w)
            nfev += int(res.nfev)
            x = res.x
        # reweight once with each channel's residual spread, then refit the whole record
        r_t, r_w = channels(x)
        if d.tr is not None and r_t.size > len(names):
            sig_t = float(np.sqrt(np.sum(r_t ** 2) / (r_t.size - len(names))))
        if not d.quantized and r_w.size > len(names):
            sig_w = float(np.sqrt(np.sum(r_w ** 2) / (r_w.size - len(names))))
        res, channels = _fit(model, names, x, fixed, n_all, sig_t, sig_w)
        # residual variance of the channel that carries the noise: the torque sensor when there
        # is one (the tach interval residuals are then consistency terms, mostly exactly zero)
        nt = getattr(channels, "n_torque", 0)
        r_noise = res.fun[:nt] if nt > len(names) else res.fun
        s2 = float(np.sum(r_noise ** 2) / max(r_noise.size - len(names), 1))
        JtJ = res.jac.T @ res.jac
        try:
            cov = np.linalg.inv(JtJ) * s2
        except np.linalg.LinAlgError:
            cov = np.linalg.pinv(JtJ) * s2
        if d.quantized and d.tr is not None and nt > len(names):
            # the tach bins bound the estimate over its whole spread, which J^T J at the optimum
            # (the few rows the model leaves a bin in) does not count: the sampling spread of the
            # estimator itself, by a linearized parametric bootstrap
            boot = _bootstrap_cov(model, names, res.x, fixed, sig_w, s2, res.jac[:nt])
            if boot is not None:
                cov = boot
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        nfev += int(res.nfev)
        vals = dict(fixed)
        vals.update(zip(names, res.x, strict=False))
        # ID-005: a parameter the data do not constrain (a Jacobian column that vanishes, or a
        # relative 1-sigma above the limit) is fixed at its start value and the fit repeated
        colnorm = np.linalg.norm(res.jac * scale_of(names, res.x, d.lsb), axis=0)
        at_bound = _bound_hits(names, res)
        weak = []
        for j, (n, v, s_) in enumerate(zip(names, res.x, sig, strict=False)):
            if n not in ("alpha", "beta1"):
                continue
            ref = 1.0 - v if n == "alpha" else v      # alpha sets the tanh width 1 - alpha
            if n in at_bound:
                weak.append((n, f"at its {at_bound[n]} bound"))
            elif colnorm[j] <= 1e-6 * colnorm.max():
                weak.append((n, "no sensitivity"))
            elif not abs(s_) <= _MAX_REL_SIGMA * max(abs(ref), 1e-12):
                what = "1 - alpha" if n == "alpha" else n
                weak.append((n, f"1-sigma {s_:.3g} > {_MAX_REL_SIGMA:g} x {what}"))
        if not weak:
            break
        for n, why in weak:
            fit.remove(n)
            vals[n] = initial[n]
            shown = (alpha_convert(initial[n], "rad_s", p0.signum_rate_unit) if n == "alpha"
                     else initial[n])
            notes.append(f"{n}: not constrained by the data ({why}); kept fixed at {shown:.6g}"
                         + (f" ({p0.signum_rate_unit} convention)" if n == "alpha" else ""))
    assert res is not None
    sigmas: dict[str, float | None] = {n: None for n in ALL_PARAMS}
    sigmas.update({n: float(s_) for n, s_ in zip(names, sig, strict=False)})
    params = model.params(vals)
    W, Y = model.simulate([params], np.array([vals["w0"]]), n_all)
    T = model.torque([params], W, Y)[:, 0]
    w_model = W[:, 0]
    residuals: dict[str, np.ndarray] = {}
    rms_t = None
    if d.tr is not None:
        residuals["torque_nm"] = d.tr - T
        rms_t = float(np.sqrt(np.nanmean(residuals["torque_nm"] ** 2)))
    rw = np.where(d.zero, np.nan, d.w_meas - w_model)
    residuals["rate_rad_s"] = rw
    rms_w = float(np.sqrt(np.nanmean(rw ** 2))) if np.isfinite(rw).any() else None
    if not res.success:
        notes.append(f"least squares did not converge: {res.message}")
    for n, side in at_bound.items():
        if n in names and n not in ("alpha", "beta1"):
            notes.append(f"{n}: at its {side} bound {_LOWER[n] if side == 'lower' else _UPPER[n]:g} "
                         f"(the data want it beyond): its 1-sigma does not bound the truth")
    # alpha in the configured convention when that can represent it, else in the other one
    unit = p0.signum_rate_unit
    a_rad = float(vals["alpha"])
    a_out = alpha_convert(a_rad, "rad_s", unit) if "alpha" in names else float(p0.alpha)
    if not 0.0 <= a_out < 1.0:
        other = "rad_s" if unit == "rpm" else "rpm"
        a_other = alpha_convert(a_rad, "rad_s", other)
        if 0.0 <= a_other < 1.0:
            notes.append(f"alpha: the data need tanh(k w) with k = {1.0 / (1.0 - a_rad):.4g} s/rad, "
                         f"which the configured {unit} convention cannot hold (alpha would be "
                         f"{a_out:.4g}): alpha given with w in {other}")
            unit, a_out = other, a_other
        else:
            unit, a_out = "rad_s", a_rad
    ratio = ALPHA_UNIT_SCALE[unit] / ALPHA_UNIT_SCALE["rad_s"]     # d alpha_unit / d alpha_rad_s
    if sigmas["alpha"] is not None:
        sigmas["alpha"] = sigmas["alpha"] * ratio
    if "alpha" in names:
        j = names.index("alpha")
        cov = cov.copy()
        cov[j, :] *= ratio
        cov[:, j] *= ratio
    vals["alpha"] = a_out
    initial = dict(initial, alpha=(alpha_convert(initial["alpha"], "rad_s", unit)
                                   if unit != p0.signum_rate_unit or initial["alpha"] != cfg_vals["alpha"]
                                   else float(p0.alpha)))
    params = dataclasses.replace(params, alpha=a_out, signum_rate_unit=unit)
    if at_bound:
        at_bound = {n: v for n, v in at_bound.items() if n in names}
    return IdentResult(values={**{n: float(vals[n]) for n in ALL_PARAMS}, "w0": float(vals["w0"])},
                       sigmas=sigmas, fitted=tuple(names), covariance=cov, residuals=residuals,
                       model={"t_s": d.t, "rate_rad_s": w_model, "reaction_torque_nm": T,
                              "rate_meas_rad_s": d.w_meas},
                       params=params, initial=initial, alpha_unit=unit, at_bound=sorted(at_bound),
                       channel_sigma={"torque_nm": sig_t if d.tr is not None else None,
                                      "rate_rad_s": sig_w},
                       rate_weighting=rate_weighting, notes=notes, rms_torque_residual_nm=rms_t,
                       rms_rate_residual_rad_s=rms_w, nfev=nfev, success=bool(res.success))


__all__ = ["identify", "IdentResult", "IdentError", "initial_guess", "PARAM_FIELDS", "ALL_PARAMS"]
