"""The dither map's computation: the paper's dither sweep (Stetson 1993, Fig. 4) and a steady-state map
(the command and its figures: ``tools.dither_map``).

(1) Sweep (Fig. 4): a Table 1 wheel at rest (w = 0, y = 0) with zero mean command receives a dither
    C2 sin(phase), C2 = beta2, phase = g0 s + 0.5 g_rate s^2, whose frequency rises linearly from
    0.25 to 22 rad/s over ``SWEEP_DURATION_S`` = 300 s (0.0725 rad/s^2: the first dither cycle takes
    10 s, so the low-frequency end is quasi-static).
(2) Map (beyond the paper): dither amplitude 0.5..2 x beta2 against frequency 0.25..5 x the rest
    frequency sqrt(beta1 beta2^2 / J), always containing the paper's points (C2 = beta2, 2 beta2;
    gamma = 0.25, 2, 7.45, 15, 22, 37 rad/s). All grid points are integrated in ONE batched kernel call
    (one wheel per point, fixed frequency each); after a settling time of several periods of the
    slowest dither and several rest-oscillation decay times 2J/D, each wheel is averaged over an integer
    number of its own dither periods: effective friction mean|y|, peak |y|, signed mean y (the paper's
    a0, Eq. 13), peak |w|.

Units: torque N-m, rate and frequency rad/s, time s.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from rwdither.fsw.config import WheelParams
from rwdither.sim.wheel import WheelBatch

# the isolated-wheel step: the map reaches 5x the rest frequency (37 rad/s), where the vehicle
# plant's plant.dt_s (20 ms) would be too coarse; 2.5 ms leaves the map unchanged to 5 digits
DEFAULT_DT_S = 2.5e-3
log = logging.getLogger(__name__)

SWEEP_GAMMA_START_RAD_S = 0.25
SWEEP_GAMMA_END_RAD_S = 22.0
SWEEP_DURATION_S = 300.0
PAPER_GAMMAS_RAD_S = (0.25, 2.0, 7.45, 15.0, 22.0, 37.0)
PAPER_C2_FACTORS = (1.0, 2.0)          # x beta2
AMP_RANGE = (0.5, 2.0)                 # x beta2
FREQ_RANGE = (0.25, 5.0)               # x rest frequency
SETTLE_PERIODS = 3.0                   # of the slowest dither
SETTLE_DECAY_TIMES = 5.0               # of 2J/D (rest-oscillation envelope)
AVERAGE_PERIODS = 2.0                  # of the slowest dither; each wheel uses whole own periods
SAMPLES_PER_FASTEST_PERIOD = 30        # record spacing for the peak (peak error < 1 - cos(pi/30))

# What the paper reports for the Fig. 4 experiment (text p. 3) and its design rule (conclusion).
PAPER_CLAIMS = {
    "low_gamma": "relay-like +/-0.014 N-m loop with hysteresis (pure coulomb behaviour)",
    "high_gamma": "smooth ellipse, less than one half of the coulomb torque (|y| < beta2/2)",
    "design_rule": "C2 <= 2 beta2, gamma = 3..5 x rest frequency",
}


# --------------------------------------------------------------------------------------------
# Sweep (Fig. 4)
# --------------------------------------------------------------------------------------------

def run_sweep(params: WheelParams, c2_nm: float | None = None,
              gamma_start_rad_s: float = SWEEP_GAMMA_START_RAD_S,
              gamma_end_rad_s: float = SWEEP_GAMMA_END_RAD_S,
              duration_s: float = SWEEP_DURATION_S, dt_s: float = 2.5e-3,
              record_every_s: float = 5e-3) -> dict[str, Any]:
    """Fig. 4: linear-frequency dither sweep on one wheel starting at rest (w = 0, y = 0).

    Returns arrays ``t_s``, ``dither_nm`` (applied dither), ``gamma_rad_s`` (instantaneous
    frequency), ``rate_rad_s``, ``friction_nm``, ``motor_torque_nm`` and ``summary`` (see
    :func:`sweep_summary`). ``c2_nm`` defaults to beta2.
    """
    c2 = params.beta2_nm if c2_nm is None else float(c2_nm)
    rate = (gamma_end_rad_s - gamma_start_rad_s) / duration_s
    b = WheelBatch(params, 1, 0.0, dt_s=dt_s)
    b.y[:] = 0.0
    rec = b.run(duration_s, 0.0, c2, gamma_start_rad_s, rate, 0.0, record_every_s=record_every_s)
    t = rec["t_s"]
    out = {
        "t_s": t,
        "dither_nm": c2 * np.sin(gamma_start_rad_s * t + 0.5 * rate * t * t),
        "gamma_rad_s": gamma_start_rad_s + rate * t,
        "rate_rad_s": rec["rate_rad_s"][:, 0],
        "friction_nm": rec["friction_nm"][:, 0],
        "motor_torque_nm": rec["motor_torque_nm"][:, 0],
    }
    out["summary"] = sweep_summary(out, params, c2, gamma_start_rad_s, gamma_end_rad_s,
                                   duration_s, rate, dt_s)
    return out


def _window_stats(m: np.ndarray, rec: dict[str, np.ndarray]) -> dict[str, float]:
    y, w = rec["friction_nm"][m], rec["rate_rad_s"][m]
    return {"peak_friction_nm": float(np.max(np.abs(y))),
            "mean_abs_friction_nm": float(np.mean(np.abs(y))),
            "peak_rate_rad_s": float(np.max(np.abs(w)))}


def sweep_summary(rec: dict[str, np.ndarray], params: WheelParams, c2_nm: float, g0: float,
                  g1: float, duration_s: float, rate: float, dt_s: float) -> dict[str, Any]:
    """Low end = the first whole dither cycle; high end = gamma >= 0.9 * end frequency."""
    t = rec["t_s"]
    # first whole cycle: phase(s) = 2 pi
    t_cycle = (-g0 + math.sqrt(g0 * g0 + 4.0 * math.pi * rate)) / rate if rate > 0 else 2 * math.pi / g0
    low = t <= t_cycle
    high = rec["gamma_rad_s"] >= 0.9 * g1
    y = rec["friction_nm"]
    i_pk = int(np.argmax(np.abs(y)))
    return {
        "c2_nm": c2_nm, "gamma_start_rad_s": g0, "gamma_end_rad_s": g1,
        "duration_s": duration_s, "gamma_rate_rad_s2": rate, "dt_s": dt_s,
        "start": "rest (rate 0, friction 0), zero mean command",
        "low_gamma": {"window": f"first dither cycle, t <= {t_cycle:.2f} s, "
                                f"gamma <= {g0 + rate * t_cycle:.3f} rad/s", "t_end_s": t_cycle,
                      **_window_stats(low, rec)},
        "high_gamma": {"window": f"gamma >= {0.9 * g1:.2f} rad/s", **_window_stats(high, rec)},
        "overall": {"peak_friction_nm": float(abs(y[i_pk])),
                    "gamma_at_peak_rad_s": float(rec["gamma_rad_s"][i_pk]),
                    "peak_rate_rad_s": float(np.max(np.abs(rec["rate_rad_s"])))},
        "beta2_nm": params.beta2_nm,
        "rest_frequency_rad_s": params.rest_frequency_rad_s,
    }


# --------------------------------------------------------------------------------------------
# Steady-state map
# --------------------------------------------------------------------------------------------

def grid_axes(params: WheelParams, n_amp: int = 7, n_freq: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Grid of dither amplitudes (N-m) and frequencies (rad/s) containing the paper's points.

    Amplitudes: ``n_amp`` evenly spaced over 0.5..2 x beta2 plus beta2 and 2 beta2; frequencies:
    ``n_freq`` log-spaced over 0.25..5 x rest frequency plus 0.25, 2, 7.45, 15, 22, 37 rad/s. A grid
    value within 3 % of a paper value is replaced by the paper value.
    """
    b2, wr = params.beta2_nm, params.rest_frequency_rad_s
    amp = _merge(np.linspace(*AMP_RANGE, n_amp) if n_amp > 0 else np.array([]),
                 np.array(PAPER_C2_FACTORS)) * b2
    freq = _merge(np.geomspace(FREQ_RANGE[0] * wr, FREQ_RANGE[1] * wr, n_freq) if n_freq > 0
                  else np.array([]), np.array(PAPER_GAMMAS_RAD_S))
    return amp, freq


def _merge(base: np.ndarray, must: np.ndarray) -> np.ndarray:
    keep = [v for v in base if np.all(np.abs(v / must - 1.0) > 0.03)]
    return np.array(sorted(set(keep) | set(float(m) for m in must)))


def steady_state_plan(params: WheelParams, gammas: np.ndarray, dt_s: float) -> dict[str, float]:
    """Settling and averaging times for a fixed-frequency batch (one run for all wheels)."""
    p_max = 2.0 * math.pi / float(np.min(gammas))
    p_min = 2.0 * math.pi / float(np.max(gammas))
    tau = 2.0 * params.inertia_kg_m2 / params.viscous_nm_s_rad if params.viscous_nm_s_rad > 0 else 0.0
    settle = max(SETTLE_PERIODS * p_max, SETTLE_DECAY_TIMES * tau)
    average = AVERAGE_PERIODS * p_max
    rec_every = max(1, int(p_min / SAMPLES_PER_FASTEST_PERIOD / dt_s))
    return {"settle_s": settle, "average_s": average, "duration_s": settle + average,
            "decay_time_s": tau, "record_every_s": rec_every * dt_s, "dt_s": dt_s}


def run_grid(params: WheelParams, amps_nm: Sequence[float] | np.ndarray, gammas_rad_s: Sequence[float] | np.ndarray,
             dt_s: float = 2.5e-3, settle_s: float | None = None,
             average_s: float | None = None) -> tuple[list[dict[str, float]], dict[str, float]]:
    """Steady response to fixed-frequency dither for every (C2, gamma) pair, in ONE batch run.

    Every wheel starts at rest (w = 0, y = 0) with zero mean command. Returns the grid entries
    (``c2_nm``, ``gamma_rad_s``, ``peak_friction_nm``, ``mean_abs_friction_nm``,
    ``mean_friction_nm``, ``peak_rate_rad_s``, ``mean_rate_rad_s``, ``periods_averaged``) in
    row-major order (amplitude outer) and the timing plan actually used.
    """
    amps = np.asarray(amps_nm, float)
    gams = np.asarray(gammas_rad_s, float)
    plan = steady_state_plan(params, gams, dt_s)
    if settle_s is not None:
        plan["settle_s"] = float(settle_s)
    if average_s is not None:
        plan["average_s"] = float(average_s)
    plan["duration_s"] = plan["settle_s"] + plan["average_s"]
    A, G = np.meshgrid(amps, gams, indexing="ij")
    a, g = A.ravel(), G.ravel()
    b = WheelBatch(params, a.size, 0.0, dt_s=dt_s)
    b.y[:] = 0.0
    rec = b.run(plan["duration_s"], 0.0, a, g, 0.0, 0.0, record_every_s=plan["record_every_s"])
    t = rec["t_s"]
    t_end = b.t_s
    periods = 2.0 * math.pi / g
    n_per = np.maximum(1, np.floor(plan["average_s"] / periods + 1e-9))
    grid = []
    for i in range(a.size):
        m = t > t_end - n_per[i] * periods[i] + 1e-9
        y, w = rec["friction_nm"][m, i], rec["rate_rad_s"][m, i]
        grid.append({"c2_nm": float(a[i]), "gamma_rad_s": float(g[i]),
                     "peak_friction_nm": float(np.max(np.abs(y))),
                     "mean_abs_friction_nm": float(np.mean(np.abs(y))),
                     "mean_friction_nm": float(np.mean(y)),
                     "peak_rate_rad_s": float(np.max(np.abs(w))),
                     "mean_rate_rad_s": float(np.mean(w)),
                     "periods_averaged": int(n_per[i])})
    bad = [e for e in grid if not all(math.isfinite(v) for v in e.values())]
    if bad:
        # a diverging friction model (dahl_literal) is reported, not hidden; the JSON writer
        # turns the NaN entries into null
        log.warning("dither map: %d grid points non-finite (first at C2=%g, gamma=%g)",
                    len(bad), bad[0]["c2_nm"], bad[0]["gamma_rad_s"])
    return grid, plan


def linear_spring_peak_nm(params: WheelParams, c2_nm: float, gamma_rad_s: float) -> float:
    """Peak |y| if the bearing stayed a linear spring sigma = beta1 beta2^2 (forced oscillator)."""
    s, j, d = params.rest_stiffness_nm_rad, params.inertia_kg_m2, params.viscous_nm_s_rad
    return c2_nm * s / abs(complex(s - j * gamma_rad_s ** 2, d * gamma_rad_s))


def paper_table(grid: list[dict[str, float]], params: WheelParams) -> list[dict[str, Any]]:
    """The grid entries at the paper's points with what the paper says about them."""
    b2 = params.beta2_nm
    rows = []
    for e in grid:
        f = e["c2_nm"] / b2
        if not any(abs(f - c) < 1e-9 for c in PAPER_C2_FACTORS):
            continue
        if not any(abs(e["gamma_rad_s"] - g) < 1e-9 for g in PAPER_GAMMAS_RAD_S):
            continue
        gam = e["gamma_rad_s"]
        ratio = gam / params.rest_frequency_rad_s
        if gam <= 0.5:
            paper = "Fig. 4 low gamma: relay +/-0.014 N-m with hysteresis"
        elif abs(gam - 22.0) < 1e-9 and abs(f - 1.0) < 1e-9:
            paper = "Fig. 4 high gamma: ellipse, |y| < beta2/2"
        elif 2.9 <= ratio <= 5.05:
            paper = f"design rule: C2 <= 2 beta2, gamma 3-5 x rest ({ratio:.1f} x)"
        elif abs(ratio - 1.0) < 0.05:
            paper = "rest (solid friction) frequency"
        else:
            paper = "-"
        rows.append({**e, "c2_over_beta2": f, "gamma_over_rest": ratio,
                     "linear_spring_peak_nm": linear_spring_peak_nm(params, e["c2_nm"], gam),
                     "paper": paper})
    return rows


def compute(params: WheelParams, *, dt_s: float, sweep_s: float = SWEEP_DURATION_S,
            n_amp: int = 7, n_freq: int = 12, settle_s: float | None = None,
            average_s: float | None = None) -> dict[str, Any]:
    """Sweep + map; returns ``{"sweep": arrays+summary, "grid": [...], "plan": {...}}``."""
    sweep = run_sweep(params, duration_s=sweep_s, dt_s=dt_s)
    amps, gams = grid_axes(params, n_amp, n_freq)
    grid, plan = run_grid(params, amps, gams, dt_s=dt_s, settle_s=settle_s, average_s=average_s)
    return {"sweep": sweep, "grid": grid, "plan": plan}
