"""``rwdither sweep``: sensitivity of the crossing to the choices the paper leaves open.

One parameter at a time around the embedded scenario (each row changes one thing), for the cases
it concerns, run on the batched plant (every config of one control rate in one batch). Prints one
table per parameter, writes ``sweep.png`` and, with ``--json``, every point.
"""
from __future__ import annotations

from pathlib import Path

from rwdither.fsw import config as cfgmod

COMP_CASES = ["offset", "offset_dither", "offset_dither_fsw"]
ALL_CASES = ["uncompensated"] + COMP_CASES

# parameter -> (config path, values, cases); names are plain identifiers (``--param NAME``)
GRID: dict[str, tuple[str, list, list[str]]] = {
    "alpha": ("wheel.alpha", [0.88, 0.95, 0.98, 0.99], ALL_CASES),
    "bandwidth_rad_s": ("controller.bandwidth_rad_s", [0.05, 0.1, 0.15, 0.2, 0.3], ALL_CASES),
    "damping_ratio": ("controller.damping_ratio", [0.5, 0.7, 1.0], ALL_CASES),
    # the integrator winds up while the wheel sticks: it sets the uncompensated peak (1e5 s: PD)
    "integral_time_s": ("controller.integral_time_s", [30.0, 60.0, 200.0, 1e5], ALL_CASES),
    "rate_hz": ("controller.rate_hz", [2.0, 5.0], ALL_CASES),
    "sign_rule": ("compensation.sign_rule", ["command", "last_nonzero", "sign_bit"], COMP_CASES),
    "dither_amplitude_x_beta2": ("compensation.dither_amplitude_nm", [0.5, 1.0, 2.0], ["offset_dither"]),
    "dither_freq_rad_s": ("compensation.dither_freq_rad_s", [7.45, 15.0, 22.0, 37.0], ["offset_dither"]),
    "window_lsb": ("compensation.window_rad_s", [1.0, 2.0, 3.0], COMP_CASES),
    "offset_x_beta2": ("compensation.offset_nm", [0.8, 1.0, 1.2, 1.5], ["offset", "offset_dither"]),
    "tach_bits": ("tach.magnitude_bits", [12, 14, 16], ALL_CASES),
    # beyond the paper: unbiased viscous feed-forward (bin centre + in-window ramp), with a sign rule:
    # values are <estimator off|on>/<compensation.sign_rule>
    "rate_estimator": ("estimator", ["off/command", "on/command", "on/estimate", "on/sign_bit"], ALL_CASES),
}


# what each parameter's values are, for --help and the figure's x axes
XLABEL = {
    "alpha": "wheel.alpha, w in rpm inside tanh",
    "bandwidth_rad_s": "controller bandwidth [rad/s]",
    "damping_ratio": "controller damping ratio",
    "integral_time_s": "integral time [s], 1e5 = PD",
    "rate_hz": "control rate [Hz]",
    "sign_rule": "offset sign rule",
    "dither_amplitude_x_beta2": "dither amplitude [x beta2]",
    "dither_freq_rad_s": "dither frequency [rad/s]",
    "window_lsb": "offset window [tach LSB]",
    "offset_x_beta2": "offset C1 [x beta2]",
    "tach_bits": "tach magnitude bits",
    "rate_estimator": "rate estimator / sign rule",
}
CASE_COLORS = {"uncompensated": "C0", "offset": "C1", "offset_dither": "C2", "offset_dither_fsw": "C3"}


def register(sub) -> None:
    p = sub.add_parser("sweep", help="sensitivity of the crossing to the paper's open choices",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", help="config YAML (default: the embedded paper scenario)")
    p.add_argument("--param", action="append", choices=list(GRID), metavar="NAME",
                   help="sweep only this parameter (repeatable; default all): "
                        + "; ".join(f"{k} ({XLABEL[k]})" for k in GRID))
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value before the sweep (repeatable)")
    p.add_argument("--out", default="rwdither-out", help="output directory for the figures (default rwdither-out)")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.set_defaults(func=main)


def _override(path: str, value) -> dict:
    if path == "estimator":
        onoff, rule = str(value).split("/")
        return {"compensation": {"rate_estimator": onoff == "on", "sign_rule": rule}}
    sec, key = path.split(".")
    return {sec: {key: value}}


def points(base, params) -> list[dict]:
    lsb = base.tach_format().lsb_rad_s
    b2 = base.wheel.beta2_nm
    pts = []
    for pname in params:
        path, values, cases = GRID[pname]
        for v in values:
            real = v
            if pname.endswith("x_beta2"):
                real = v * b2
            elif pname == "window_lsb":
                real = v * lsb      # LSB of the configured tach; tach_bits keeps the window at 0.1534 rad/s
            for case in cases:
                cfg = base.with_case(case).with_overrides(_override(path, real))
                pts.append({"param": pname, "value": v, "case": case, "cfg": cfg})
    return pts


def main(args) -> int:
    from rwdither.harness import simulation as runner
    from rwdither.tools.cliutil import dumps, input_file, out_dir
    from rwdither.tools.progress import Progress
    input_file(args.config, "config")
    out = out_dir(args.out)
    base = cfgmod.load(args.config)
    if args.set:
        base = base.with_overrides(cfgmod.parse_set(args.set))
    params = args.param or list(GRID)
    pts = points(base, params)
    groups: dict = {}
    for p in pts:
        groups.setdefault(p["cfg"].controller.rate_hz, []).append(p)
    dur = base.scenario.duration_s
    with Progress(f"sweep {len(pts)} runs in {len(groups)} batch(es)", dur * len(groups),
                  unit="s simulated") as bar:
        for g, (_rate, grp) in enumerate(groups.items()):
            res = runner.run([p["cfg"] for p in grp],
                             progress=lambda done, total, g=g: bar.update_to(g * dur + done))
            for p, r in zip(grp, res, strict=False):
                p["metrics"] = r.metrics
    rows = [{"param": p["param"], "value": p["value"], "case": p["case"],
             **{k: p["metrics"][k] for k in ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s")}} for p in pts]
    best = min((r for r in rows if r["case"] != "uncompensated"), key=lambda r: r["peak_roll_error_arcsec"])
    fig = out / "sweep.png"
    _figure(rows, params, fig)
    if args.json:
        print(dumps({"points": rows, "best": best, "figure": str(fig)}, indent=2))
        return 0
    for pname in params:
        sub = [r for r in rows if r["param"] == pname]
        cases = list(dict.fromkeys(r["case"] for r in sub))
        print(f"\n{pname}: peak roll error [arcsec] / stuck [s]")
        print(f"{'value':>10}" + "".join(f"{c:>24}" for c in cases))
        for v in dict.fromkeys(r["value"] for r in sub):
            cells = []
            for c in cases:
                r = next(x for x in sub if x["value"] == v and x["case"] == c)
                cells.append(f"{r['peak_roll_error_arcsec']:>14.2f} / {r['stuck_s']:>5.1f}")
            print(f"{str(v):>10}" + "".join(f"{s:>24}" for s in cells))
    print(f"\nbest compensated point: {best['case']} with {best['param']} = {best['value']}: "
          f"{best['peak_roll_error_arcsec']:.2f} arcsec, stuck {best['stuck_s']:.1f} s")
    print(f"figure: {fig}")
    return 0


def _figure(rows, params, path: Path) -> None:
    """One panel per parameter: peak roll error of each case (one colour per case in every panel)
    at each swept value, the values evenly spaced and labelled (the paper's choice marked)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter
    n = len(params)
    ncol = 2 if n > 1 else 1
    nrow = (n + ncol - 1) // ncol
    fig, axs = plt.subplots(nrow, ncol, figsize=(10 if ncol == 2 else 6, 2.9 * nrow + 0.6), squeeze=False)
    seen: set = set()
    for ax, pname in zip(axs.ravel(), params, strict=False):
        sub = [r for r in rows if r["param"] == pname]
        values = list(dict.fromkeys(r["value"] for r in sub))
        for case in dict.fromkeys(r["case"] for r in sub):
            pts = [r for r in sub if r["case"] == case]
            xs = [values.index(r["value"]) for r in pts]
            ax.plot(xs, [r["peak_roll_error_arcsec"] for r in pts], "o-", color=CASE_COLORS.get(case, "k"),
                    label=case if case not in seen else None)
            seen.add(case)
        ax.set_xticks(range(len(values)), [_tick(v) for v in values], fontsize=8)
        ax.set_xlim(-0.4, len(values) - 0.6)
        ax.set_yscale("log")
        plain = FuncFormatter(lambda v, _: f"{v:g}")
        ax.yaxis.set_major_formatter(plain)
        lo, hi = ax.get_ylim()
        every = hi / lo < 12          # under about a decade: label every minor tick
        ax.yaxis.set_minor_formatter(FuncFormatter(
            lambda v, _, every=every: f"{v:g}" if every or f"{v:.1e}"[0] in "25" else ""))
        ax.tick_params(axis="y", which="both", labelsize=7)
        ax.set_xlabel(XLABEL.get(pname, pname), fontsize=8)
        ax.set_ylabel("peak roll err [arcsec]", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axs.ravel()[n:]:
        ax.axis("off")
    h_in = 2.9 * nrow + 0.6
    fig.suptitle("Sensitivity of the peak roll error (log scale), one parameter at a time", fontsize=10,
                 y=1 - 0.08 / h_in)
    hs, ls = [], []
    for case in CASE_COLORS:
        for a in axs.ravel():
            for h, lab in zip(*a.get_legend_handles_labels(), strict=False):
                if lab == case and case not in ls:
                    hs.append(h)
                    ls.append(case)
    fig.legend(hs, ls, loc="upper center", bbox_to_anchor=(0.5, 1 - 0.3 / h_in), ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.6 / h_in))
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _tick(v) -> str:
    if isinstance(v, float) and v >= 1e4:
        return f"{v:.0e} (PD)"
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)
