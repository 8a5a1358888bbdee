"""``rwdither dither-map``: the paper's dither sweep (Stetson 1993, Fig. 4) and a steady-state map.

(1) Sweep (Fig. 4): a Table 1 wheel at rest (w = 0, y = 0) with zero mean command receives a dither
    C2 sin(phase), C2 = beta2, phase = g0 s + 0.5 g_rate s^2, whose frequency rises linearly from
    0.25 to 22 rad/s over ``SWEEP_DURATION_S`` = 300 s (0.0725 rad/s^2: the first dither cycle takes
    10 s, so the low-frequency end is quasi-static). Figure: dither torque vs time (Fig. 4a) and
    friction torque y vs wheel rate coloured by instantaneous frequency (Fig. 4b).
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

import argparse
import dataclasses
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rwdither.fsw import config as fsw_config
from rwdither.fsw.config import WheelParams
from rwdither.fsw.errors import ExitCode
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


def run_grid(params: WheelParams, amps_nm: Sequence[float], gammas_rad_s: Sequence[float],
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


def format_table(rows: list[dict[str, Any]], params: WheelParams) -> str:
    b2 = params.beta2_nm
    lines = [f"{'C2/b2':>5} {'gamma':>7} {'g/w_r':>6} {'peak|y|':>9} {'/b2':>6} {'mean|y|':>9} "
             f"{'/b2':>6} {'lin.peak':>9} {'peak|w|':>9}  paper",
             f"{'':>5} {'rad/s':>7} {'':>6} {'N-m':>9} {'':>6} {'N-m':>9} {'':>6} {'N-m':>9} "
             f"{'rad/s':>9}"]
    for r in rows:
        lines.append(f"{r['c2_over_beta2']:5.2f} {r['gamma_rad_s']:7.2f} {r['gamma_over_rest']:6.2f} "
                     f"{r['peak_friction_nm']:9.5f} {r['peak_friction_nm'] / b2:6.2f} "
                     f"{r['mean_abs_friction_nm']:9.5f} {r['mean_abs_friction_nm'] / b2:6.2f} "
                     f"{r['linear_spring_peak_nm']:9.5f} {r['peak_rate_rad_s']:9.5f}  {r['paper']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Figures (matplotlib, Agg)
# --------------------------------------------------------------------------------------------

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _colored_line(ax, x, y, c, cmap="viridis", norm=None):
    from matplotlib.collections import LineCollection
    pts = np.column_stack([x, y]).reshape(-1, 1, 2)
    lc = LineCollection(np.concatenate([pts[:-1], pts[1:]], axis=1), cmap=cmap, norm=norm,
                        linewidths=0.8)
    lc.set_array(c[:-1])
    ax.add_collection(lc)
    ax.autoscale()
    return lc


def plot_sweep(sweep: dict[str, Any], params: WheelParams, path: Path, dpi: int = 110) -> Path:
    """Fig. 4a/4b: dither vs time; y vs w coloured by frequency; zooms on both ends."""
    plt = _plt()
    from matplotlib.colors import Normalize
    s = sweep["summary"]
    b2 = params.beta2_nm
    t, d, g = sweep["t_s"], sweep["dither_nm"], sweep["gamma_rad_s"]
    w, y = sweep["rate_rad_s"], sweep["friction_nm"]
    norm = Normalize(s["gamma_start_rad_s"], s["gamma_end_rad_s"])
    fig, axs = plt.subplots(2, 2, figsize=(10, 7.2))
    ax = axs[0, 0]
    ax.plot(t, d, lw=0.25, color="C0")
    ax.set(xlabel="time (s)", ylabel="dither torque (N-m)",
           title=f"(a) dither C2={s['c2_nm']:.3f} N-m, gamma {s['gamma_start_rad_s']:g}"
                 f"->{s['gamma_end_rad_s']:g} rad/s in {s['duration_s']:g} s")
    ax2 = ax.twinx()
    ax2.plot(t, g, color="C3", lw=1.0)
    ax2.set_ylabel("gamma (rad/s)", color="C3")
    ax = axs[0, 1]
    lc = _colored_line(ax, w, y, g, norm=norm)
    ax.set(xlabel="wheel rate (rad/s)", ylabel="friction torque y (N-m)",
           title="(b) friction vs rate, whole sweep")
    for v in (b2, -b2):
        ax.axhline(v, color="k", lw=0.5, ls="--")
    fig.colorbar(lc, ax=ax, label="gamma (rad/s)")
    low = t <= s["low_gamma"]["t_end_s"]
    ax = axs[1, 0]
    _colored_line(ax, w[low], y[low], g[low], norm=norm)
    ax.set(xlabel="wheel rate (rad/s)", ylabel="y (N-m)",
           title=f"(c) first cycle (gamma <= {g[low][-1]:.2f} rad/s): peak |y| = "
                 f"{s['low_gamma']['peak_friction_nm'] / b2:.2f} beta2")
    for v in (b2, -b2):
        ax.axhline(v, color="k", lw=0.5, ls="--")
    high = g >= 0.9 * s["gamma_end_rad_s"]
    ax = axs[1, 1]
    _colored_line(ax, w[high], y[high], g[high], norm=norm)
    ax.set(xlabel="wheel rate (rad/s)", ylabel="y (N-m)",
           title=f"(d) gamma >= {0.9 * s['gamma_end_rad_s']:.1f} rad/s: peak |y| = "
                 f"{s['high_gamma']['peak_friction_nm'] / b2:.2f} beta2")
    for v in (b2 / 2, -b2 / 2):
        ax.axhline(v, color="k", lw=0.5, ls=":")
    for a in axs.flat:
        a.grid(True, lw=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _edges(v: np.ndarray, log_scale: bool) -> np.ndarray:
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1])
    m = np.sqrt(v[:-1] * v[1:]) if log_scale else 0.5 * (v[:-1] + v[1:])
    first = v[0] ** 2 / m[0] if log_scale else 2 * v[0] - m[0]
    last = v[-1] ** 2 / m[-1] if log_scale else 2 * v[-1] - m[-1]
    return np.concatenate([[first], m, [last]])


def plot_grid(grid: list[dict[str, float]], params: WheelParams, path: Path, dpi: int = 110) -> Path:
    """Heat maps of peak |y| / beta2 and mean |y| / beta2 over (gamma, C2)."""
    plt = _plt()
    from matplotlib.colors import LogNorm
    b2, wr = params.beta2_nm, params.rest_frequency_rad_s
    amps = np.array(sorted({e["c2_nm"] for e in grid}))
    gams = np.array(sorted({e["gamma_rad_s"] for e in grid}))
    ia = {v: i for i, v in enumerate(amps)}
    ig = {v: i for i, v in enumerate(gams)}
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.4))
    for ax, key, title in ((axs[0], "peak_friction_nm", "peak |y| / beta2"),
                           (axs[1], "mean_abs_friction_nm", "mean |y| / beta2 (effective friction)")):
        z = np.full((amps.size, gams.size), np.nan)
        for e in grid:
            z[ia[e["c2_nm"]], ig[e["gamma_rad_s"]]] = e[key] / b2
        zmin = max(np.nanmin(z), 1e-3)
        pc = ax.pcolormesh(_edges(gams, True), _edges(amps / b2, False), z, cmap="magma",
                           norm=LogNorm(zmin, max(np.nanmax(z), zmin * 10)), shading="flat")
        if np.nanmin(z) < 0.5 < np.nanmax(z):
            cs = ax.contour(gams, amps / b2, z, levels=[0.5], colors=["w"], linewidths=0.9)
            ax.clabel(cs, fmt={0.5: "0.5"}, fontsize=7)
        fig.colorbar(pc, ax=ax)
        ax.set_xscale("log")
        for gp in PAPER_GAMMAS_RAD_S:
            for cp in PAPER_C2_FACTORS:
                ax.plot(gp, cp, "o", mfc="none", mec="w", ms=6)
        for k in (3.0, 5.0):
            ax.axvline(k * wr, color="c", ls="-", lw=0.8)
        ax.axvline(wr, color="w", ls="--", lw=0.6)
        ax.set(xlabel="dither frequency gamma (rad/s)", ylabel="C2 / beta2", title=title)
    fig.suptitle("Steady dither response of the Table 1 wheel at zero mean speed "
                 f"(rest freq {wr:.2f} rad/s dashed; 3x and 5x cyan; paper points circled)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------

def compute(params: WheelParams, *, dt_s: float, sweep_s: float = SWEEP_DURATION_S,
            n_amp: int = 7, n_freq: int = 12, settle_s: float | None = None,
            average_s: float | None = None) -> dict[str, Any]:
    """Sweep + map; returns ``{"sweep": arrays+summary, "grid": [...], "plan": {...}}``."""
    sweep = run_sweep(params, duration_s=sweep_s, dt_s=dt_s)
    amps, gams = grid_axes(params, n_amp, n_freq)
    grid, plan = run_grid(params, amps, gams, dt_s=dt_s, settle_s=settle_s, average_s=average_s)
    return {"sweep": sweep, "grid": grid, "plan": plan}


def _json_safe(obj: Any) -> Any:
    """Non-finite floats -> None (strict JSON has no NaN/inf); numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _main(args: argparse.Namespace) -> int:
    cfg = fsw_config.load(args.config)
    params = cfg.wheel
    if params.friction_model == "dahl_literal":
        log.warning("dither map with the literal Eq. 3 square: may diverge")
    dt_s = args.dt if args.dt is not None else DEFAULT_DT_S
    if not (0 < dt_s <= 0.01):
        print(f"rwdither dither-map: --dt must be in (0, 0.01] s, got {dt_s}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    for name in ("sweep_s", "settle_s", "average_s"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            print(f"rwdither dither-map: --{name.replace('_', '-')} must be > 0", file=sys.stderr)
            return ExitCode.BAD_INPUT
    res = compute(params, dt_s=dt_s, sweep_s=args.sweep_s, n_amp=args.amp_points,
                  n_freq=args.freq_points, settle_s=args.settle_s, average_s=args.average_s)
    rows = paper_table(res["grid"], params)
    doc = {"grid": res["grid"], "sweep": res["sweep"]["summary"], "plan": res["plan"],
           "paper_points": rows, "paper_claims": PAPER_CLAIMS,
           "wheel": dataclasses.asdict(params), "config_hash": cfg.hash}
    out = Path(args.out)
    figs = []
    if not args.no_figures:
        figs.append(str(plot_sweep(res["sweep"], params, out / "dither_sweep_fig4.png")))
        figs.append(str(plot_grid(res["grid"], params, out / "dither_map.png")))
    doc["figures"] = figs
    out.mkdir(parents=True, exist_ok=True)
    (out / "dither_map.json").write_text(json.dumps(_json_safe(doc), indent=1, allow_nan=False))
    if args.json:
        json.dump(_json_safe(doc), sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    s = doc["sweep"]
    b2 = params.beta2_nm
    print(f"Fig. 4 sweep: C2 = {s['c2_nm']:.4f} N-m, gamma {s['gamma_start_rad_s']:g} -> "
          f"{s['gamma_end_rad_s']:g} rad/s over {s['duration_s']:g} s, dt {dt_s:g} s, from rest")
    for k in ("low_gamma", "high_gamma"):
        w = s[k]
        print(f"  {k:10s} ({w['window']}): peak |y| {w['peak_friction_nm']:.5f} N-m "
              f"({w['peak_friction_nm'] / b2:.2f} beta2), mean |y| {w['mean_abs_friction_nm']:.5f}, "
              f"peak |w| {w['peak_rate_rad_s']:.4f} rad/s")
    o = s["overall"]
    print(f"  overall peak |y| {o['peak_friction_nm']:.4f} N-m ({o['peak_friction_nm'] / b2:.1f} beta2) "
          f"at gamma {o['gamma_at_peak_rad_s']:.2f} rad/s; peak |w| {o['peak_rate_rad_s']:.3f} rad/s")
    p = doc["plan"]
    print(f"\nSteady-state map: {len(doc['grid'])} wheels in one batch run of {p['duration_s']:.1f} s "
          f"(settle {p['settle_s']:.1f} s, average whole periods within the last {p['average_s']:.1f} s)")
    print(format_table(rows, params))
    print(f"paper: low gamma: {PAPER_CLAIMS['low_gamma']}; high gamma: {PAPER_CLAIMS['high_gamma']}")
    for f in figs:
        print(f"wrote {f}")
    print(f"wrote {out / 'dither_map.json'}")
    return 0


def register(subparsers) -> None:
    """Add ``dither-map`` to the ``rwdither`` CLI."""
    p = subparsers.add_parser(
        "dither-map", help="Fig. 4 dither sweep and a steady-state dither amplitude/frequency map",
        description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=None, help="config YAML (default: embedded paper config)")
    p.add_argument("--out", default="rwdither-out", help="output directory for figures and JSON")
    p.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    p.add_argument("--dt", type=float, default=None,
                   help=f"RK4 step in s (default {DEFAULT_DT_S}: finer than the vehicle plant's, for dither up to 37 rad/s)")
    p.add_argument("--sweep-s", type=float, default=SWEEP_DURATION_S,
                   help=f"sweep duration in s (default {SWEEP_DURATION_S:g})")
    p.add_argument("--amp-points", type=int, default=7, help="amplitudes in 0.5..2 beta2 (+ paper's)")
    p.add_argument("--freq-points", type=int, default=12,
                   help="log-spaced frequencies in 0.25..5 x rest frequency (+ paper's)")
    p.add_argument("--settle-s", type=float, default=None, help="override the settling time (s)")
    p.add_argument("--average-s", type=float, default=None, help="override the averaging span (s)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=_main)
