"""``rwdither coastdown``: Eq. 7 eigenvalues and the simulated coast-to-rest reaction torque (Fig. 3b).

The wheel spins down from ``--rate`` with no motor torque; after it stops, the pre-sliding spring
rings at the rest frequency. Reported:

- ``eigenvalues``: Eq. 7 (linearized about w = y = 0);
- ``damped_freq_rad_s``: from the zero crossings of the reaction torque after the stop;
- ``decay_s``: from the stop until the reaction-torque peaks stay below 3 % of beta2;
- ``linear_decay_s``: the same threshold for the linear model's envelope, ln(beta2/(0.03 beta2))/(D/2J);
- a sensitivity table of decay time and frequency against alpha and the rate unit inside tanh.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from rwdither.analysis.coastdown import linear_decay_s, sensitivity, simulate
from rwdither.analysis.metrics import coastdown_metrics as analyze
from rwdither.fsw import config as cfgmod
from rwdither.tools.cliutil import dumps


def register(sub) -> None:
    p = sub.add_parser("coastdown", help="eigenvalues (Eq. 7) and the coast-to-rest torque history (Fig. 3b)")
    p.add_argument("--config", help="config YAML (default: embedded)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable)")
    p.add_argument("--rate", type=float, default=10.0, help="initial wheel rate, rad/s (default 10)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    p.add_argument("--out", default="rwdither-out", help="output directory for the figure (default rwdither-out)")
    p.add_argument("--log", help="write the high-rate coast-down record (tach + reaction torque) to this log "
                                 "(an existing file is refused unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file named by --log")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the alpha sensitivity table")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.set_defaults(func=main)


def main(args) -> int:
    from rwdither.sim.wheel import eigenvalues
    from rwdither.tools.cliutil import UsageError, input_file, number, out_dir, output_file
    number(args.rate, "--rate", lo=0.0, lo_open=True, hi=1000.0)
    number(args.duration, "--duration", lo=1.0, hi=3600.0)
    input_file(args.config, "--config")
    # every output checked before the simulation: a bad --out or --log fails now (exit 2), not after it
    if args.log:
        output_file(args.log, "--log", overwrite=args.overwrite, protect=[args.config])
    out = out_dir(args.out)
    fig = out / "coastdown.png"
    output_file(fig, "--out", overwrite=True, protect=[args.config])
    cfg = cfgmod.load(args.config)
    if args.set:
        cfg = cfg.with_overrides(cfgmod.parse_set(args.set))
    wp = cfg.wheel
    ev = eigenvalues(wp)
    t, w, tr, tm = simulate(wp, args.rate, args.duration)
    m = analyze(t, w, tr, wp.beta2_nm)
    if m["stop_t_s"] is None:
        raise UsageError(f"--duration: the wheel did not stop within {args.duration:g} s from {args.rate:g} rad/s; "
                         "give a longer --duration or a lower --rate")
    linear_decay = linear_decay_s(wp)
    sens = [] if args.no_sensitivity else sensitivity(wp, args.rate, args.duration)

    def write_files() -> None:
        """The figure and the log, after the results are printed (a failing write leaves them)."""
        sys.stdout.flush()
        _figure(t, w, tr, m, wp, linear_decay, fig)
        if args.log:
            from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
            fmt = cfg.tach_format()
            cols = ["t_s", "tach_counts", "tach_sign", "rate_rad_s", "reaction_torque_nm", "motor_torque_nm"]
            with TelemetryLogWriter(args.log, make_meta(cfg, kind="coastdown", initial_rate_rad_s=args.rate),
                                    cols, overwrite=True) as lw:
                for i in range(len(t)):
                    c, s = fmt.encode(float(w[i]))
                    lw.write({"t_s": float(t[i]), "tach_counts": c, "tach_sign": s, "rate_rad_s": float(w[i]),
                              "reaction_torque_nm": float(tr[i]), "motor_torque_nm": float(tm[i])})
    result = {"eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
              "damped_freq_rad_s": m["damped_freq_rad_s"], "decay_s": m["decay_s"],
              "stop_t_s": m["stop_t_s"], "linear_decay_s": linear_decay,
              "rest_frequency_rad_s": wp.rest_frequency_rad_s,
              "alpha": wp.alpha, "signum_rate_unit": wp.signum_rate_unit,
              "paper": {"eigenvalues": [[-0.1, 7.45], [-0.1, -7.45]], "damped_freq_rad_s": 7.2,
                        "decay_s_measured": 8.0, "decay_s_linear": 33.0},
              "sensitivity": sens, "figure": str(fig), "log": args.log}
    if args.json:
        print(dumps(result, indent=2))
        write_files()
        return 0
    print(f"rwdither coastdown: Table 1 wheel from {args.rate:g} rad/s, alpha {wp.alpha:g} "
          f"(w in {wp.signum_rate_unit} inside tanh), friction model {wp.friction_model}")
    print()
    print(f"{'':<34}{'ours':>16}{'paper':>16}")
    print(f"{'eigenvalues (Eq. 7) [rad/s]':<34}{f'{ev[0].real:.3f} +/- j{abs(ev[0].imag):.3f}':>16}"
          f"{'-0.1 +/- j7.45':>16}")
    fd = m["damped_freq_rad_s"]
    print(f"{'damped frequency [rad/s]':<34}{(f'{fd:.2f}' if fd else '-'):>16}{'7.2 (measured)':>16}")
    dk = m["decay_s"]
    print(f"{'decay to 3% beta2 [s]':<34}{(f'{dk:.1f}' if dk is not None else '-'):>16}{'8 (measured)':>16}"
          + (f"\n  decay not measured: {m['decay_reason']}" if dk is None else ""))
    print(f"{'decay, linear model [s]':<34}{linear_decay:>16.1f}{'33':>16}")
    if sens:
        print()
        print("sensitivity: decay to 3 % of beta2 after the stop, against the tanh smoothing")
        print(f"{'alpha':>8}{'unit':>8}{'tanh width [rad/s]':>20}{'decay [s]':>12}{'freq [rad/s]':>14}")
        for row in sens:
            f = row["damped_freq_rad_s"]
            d = row["decay_s"]
            print(f"{row['alpha']:>8g}{row['unit']:>8}{row['tanh_width_rad_s']:>20.4g}"
                  f"{(f'{d:.1f}' if d is not None else '-'):>12}"
                  f"{(f'{f:.2f}' if f else '-'):>14}")
    print()
    write_files()
    print(f"figure: {fig}" + (f"; log: {args.log}" if args.log else ""))
    return 0


def _figure(t, w, tr, m, wp, linear_decay, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5))
    ax[0].plot(t, tr * 1e3, lw=0.7, color="k", label="simulated reaction torque T_r")
    if m["stop_t_s"] is not None:
        ts = m["stop_t_s"]
        tt = t[t >= ts]
        env = wp.beta2_nm * np.exp(-wp.viscous_nm_s_rad / (2 * wp.inertia_kg_m2) * (tt - ts)) * 1e3
        ax[0].plot(tt, env, "C3--", lw=1, label="linear-model envelope (Eq. 7 real part)")
        ax[0].plot(tt, -env, "C3--", lw=1)
        ax[0].axvline(ts, color="C0", ls=":", lw=1, label=f"stop at {ts:.1f} s")
        if m["decay_s"] is not None:
            ax[0].axvline(ts + m["decay_s"], color="C2", ls=":", lw=1,
                          label=f"decayed (3 %) after {m['decay_s']:.1f} s")
    ax[0].axhspan(-0.03 * wp.beta2_nm * 1e3, 0.03 * wp.beta2_nm * 1e3, color="0.85")
    if m["stop_t_s"] is not None:
        ax[0].set_xlim(m["stop_t_s"] - 2.0, m["stop_t_s"] + max(15.0, 1.5 * linear_decay))
        ax[0].set_ylim(-1.6 * wp.beta2_nm * 1e3, 1.6 * wp.beta2_nm * 1e3)
    ax[0].set_xlabel("time [s] (zoom on the stop)")
    ax[0].set_ylabel("reaction torque [mN-m]")
    ax[0].legend(fontsize=8, loc="upper right")
    ax[1].plot(t, w, lw=0.8)
    ax[1].set_ylabel("wheel rate [rad/s]")
    ax[1].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    fd = m["damped_freq_rad_s"]
    fig.suptitle(f"Coast-down to rest (cf. paper Fig. 3b): ringing at {fd:.2f} rad/s, decays in {m['decay_s']:.1f} s "
                 f"(linear model {linear_decay:.0f} s)" if fd and m["decay_s"] is not None else "Coast-down to rest",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
