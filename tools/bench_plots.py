"""``rwdither bench``'s figures: each experiment's measured series (the coast-down's rate and
reaction torque, the reversals, the dither sweep, the zero crossing against the simulation)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def figures(res, flight, args, out: Path) -> list[str]:
    """The simulation's figures for the bench's experiments (matplotlib Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    path = out / f"bench_{args.experiment}.png"
    if res.get("loop") is None or res.get("backend_fault") is not None and args.experiment != "reversal":
        return []                     # not measured: no figure
    if args.experiment == "coastdown":
        t, w, tr, m = res["series"]
        if m["stop_t_s"] is None:
            return []
        coastdown_figure(t, w, tr, m, flight.wheel, path)
        return [str(path)]
    if args.experiment == "zero-crossing":
        from rwdither.tools import plots
        # the result's roll command is the momentum proxy's (-T_r by construction); the flight
        # code's command to the bench drive is in the phase's records
        lp = res["loop"]
        r = res["result"]
        sent = np.array([rec["cmd_torque_nm_1"] for rec in lp.records][:len(r.t_s)])
        cmd = sent if len(sent) == len(r.t_s) else None
        return [str(f) for f in plots.case_figure(r, f"bench HIL {res['metrics']['case']}", path,
                                                   command_nm=cmd, command_label="flight command to the drive")]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5), sharex=args.experiment == "reversal")
    loops = res["loop"]
    items = loops.items() if isinstance(loops, dict) else [
        (f"gamma {row['gamma_rad_s']:g} rad/s", lp) for row, lp in zip(res["metrics"]["sweep"], loops, strict=False)]
    from rwdither.tools.plots import line_styles, same_note, style
    # cases whose traces lie on one another (offset and offset_dither) each keep a style of their own
    styles = line_styles({name: np.array([h["rate_rad_s"] for h in lp.hr]) for name, lp in items})
    for name, lp in items:
        t = np.array([h["t_s"] for h in lp.hr]) - lp.t0
        w = np.array([h["rate_rad_s"] for h in lp.hr])
        tr = np.array([h["reaction_torque_nm"] for h in lp.hr])
        if args.experiment == "reversal":
            st = res["metrics"]["cases"][name]["stuck_s"]
            ks = styles[name]
            ax[0].plot(t, w, **style(ks, 1.0),
                       label=(f"{name} (stuck {st:.1f} s)" if st is not None else f"{name} (not measured)")
                       + same_note(ks))
            ax[1].plot(t, tr * 1e3, label=name + same_note(ks), **style(ks, 0.7))
        else:
            fr = np.array([h["drive_torque_nm"] for h in lp.hr]) + tr
            ax[0].plot(t, fr * 1e3, lw=0.7, label=name)
            ax[1].plot(w, fr * 1e3, lw=0.7, label=name)
    if args.experiment == "reversal":
        ax[0].set_ylabel("wheel rate [rad/s]")
        ax[0].axhline(0, color="k", lw=0.5)
        ax[1].set_ylabel("reaction torque [mN-m]")
        ax[1].set_xlabel("time from ramp start [s]")
        fig.suptitle("Bench reversal through zero rate under a torque ramp", fontsize=10)
    else:
        ax[0].set_ylabel("bearing torque T_m + T_r [mN-m]")
        ax[0].set_xlabel("time in dwell [s]")
        ax[1].set_xlabel("wheel rate [rad/s]")
        ax[1].set_ylabel("bearing torque [mN-m]")
        fig.suptitle("Bench dither sweep (C2 = beta2): bearing torque (cf. paper Fig. 4b)", fontsize=10)
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return [str(path)]


def coastdown_figure(t, w, tr, m, wp, path: Path) -> None:
    """The bench coast-down: the *measured* reaction torque after the stop (zoom, up to the end of the
    record) with the linear model's envelope for reference, and the drive's rate."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5))
    ts = m["stop_t_s"]
    ax[0].plot(t, tr * 1e3, lw=0.7, color="k", label="measured reaction torque T_r (torque sensor)")
    tt = t[t >= ts]
    env = wp.beta2_nm * np.exp(-wp.viscous_nm_s_rad / (2 * wp.inertia_kg_m2) * (tt - ts)) * 1e3
    ax[0].plot(tt, env, "C3--", lw=1, label="linear-model envelope (Eq. 7 real part)")
    ax[0].plot(tt, -env, "C3--", lw=1)
    ax[0].axvline(ts, color="C0", ls=":", lw=1, label=f"stop at {ts:.1f} s")
    if m["decay_s"] is not None:
        ax[0].axvline(ts + m["decay_s"], color="C2", ls=":", lw=1, label=f"decayed (3 %) after {m['decay_s']:.1f} s")
    else:
        ax[0].plot([], [], " ", label="decay not measured: the record ends too soon after the stop")
    ax[0].axhspan(-0.03 * wp.beta2_nm * 1e3, 0.03 * wp.beta2_nm * 1e3, color="0.85")
    linear_decay = math.log(1 / 0.03) / (wp.viscous_nm_s_rad / (2 * wp.inertia_kg_m2))
    ax[0].set_xlim(ts - 2.0, min(float(t[-1]), ts + max(15.0, 1.5 * linear_decay)))   # never past the data
    ax[0].set_ylim(-1.6 * wp.beta2_nm * 1e3, 1.6 * wp.beta2_nm * 1e3)
    ax[0].set_xlabel("bench time [s] (zoom on the stop)")
    ax[0].set_ylabel("reaction torque [mN-m]")
    ax[0].legend(fontsize=8, loc="upper right")
    ax[1].plot(t, w, lw=0.8)
    ax[1].set_xlim(float(t[0]), float(t[-1]))
    ax[1].set_ylabel("drive rate [rad/s]")
    ax[1].set_xlabel("bench time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    fd = m["damped_freq_rad_s"]
    fig.suptitle("Bench coast-down to rest (cf. paper Fig. 3a): "
                 + (f"ringing at {fd:.2f} rad/s" if fd else "ringing frequency not measured") + ", "
                 + (f"decays in {m['decay_s']:.1f} s" if m["decay_s"] is not None else "decay not measured"),
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
