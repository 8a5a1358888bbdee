"""``rwdither dither-map``: the paper's dither sweep (Stetson 1993, Fig. 4) and a steady-state map.

The computation is ``analysis.dither_map`` (sweep, map, the paper's table); this module is the
command: its options, the printed table, the JSON document and the figures: dither torque vs time
(Fig. 4a) and friction torque y vs wheel rate coloured by instantaneous frequency (Fig. 4b); the map
of peak and mean friction over amplitude x frequency.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from rwdither.analysis.dither_map import (
    DEFAULT_DT_S,
    PAPER_C2_FACTORS,
    PAPER_CLAIMS,
    PAPER_GAMMAS_RAD_S,
    SWEEP_DURATION_S,
    compute,
    paper_table,
)
from rwdither.fsw import config as fsw_config
from rwdither.fsw.config import WheelParams
from rwdither.fsw.errors import ExitCode

log = logging.getLogger(__name__)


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
    lc = LineCollection(list(np.concatenate([pts[:-1], pts[1:]], axis=1)), cmap=cmap, norm=norm,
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
