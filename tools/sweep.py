"""``rwdither sweep``: sensitivity of the crossing to the choices the paper leaves open.

One parameter at a time around the embedded scenario (each row changes one thing), for the cases
it concerns, run on the batched plant (every config of one control rate in one batch). Prints one
table per parameter, writes ``sweep.png`` and, with ``--json``, every point.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from rwdither.fsw import config as cfgmod

COMP_CASES = ["offset", "offset_dither", "offset_dither_fsw"]
ALL_CASES = ["uncompensated"] + COMP_CASES

# parameter -> (config path, values, cases)
GRID = {
    "alpha (w in rpm)": ("wheel.alpha", [0.88, 0.95, 0.98, 0.99], ALL_CASES),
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
    # beyond the paper: unbiased viscous feed-forward (bin centre + in-window ramp), with a sign rule
    "rate_estimator/sign_rule": ("estimator", ["off/command", "on/command", "on/estimate", "on/sign_bit"], ALL_CASES),
}


def register(sub) -> None:
    p = sub.add_parser("sweep", help="sensitivity of the crossing to the paper's open choices")
    p.add_argument("config", nargs="?")
    p.add_argument("--param", action="append", choices=list(GRID), help="sweep only these (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--out", default="rwdither-out")
    p.add_argument("--json", action="store_true")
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
    base = cfgmod.load(args.config)
    if args.set:
        base = base.with_overrides(cfgmod.parse_set(args.set))
    params = args.param or list(GRID)
    pts = points(base, params)
    groups: dict = {}
    for p in pts:
        groups.setdefault(p["cfg"].controller.rate_hz, []).append(p)
    t0 = time.monotonic()
    done = 0
    for rate, grp in groups.items():
        print(f"sweep: {len(grp)} runs at {rate:g} Hz in one batch ...", file=sys.stderr)
        res = runner.run([p["cfg"] for p in grp])
        for p, r in zip(grp, res):
            p["metrics"] = r.metrics
        done += len(grp)
        print(f"sweep: {done}/{len(pts)} runs done, {time.monotonic() - t0:.1f} s", file=sys.stderr)
    rows = [{"param": p["param"], "value": p["value"], "case": p["case"],
             **{k: p["metrics"][k] for k in ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s")}} for p in pts]
    best = min((r for r in rows if r["case"] != "uncompensated"), key=lambda r: r["peak_roll_error_arcsec"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig = out / "sweep.png"
    _figure(rows, params, fig)
    if args.json:
        print(json.dumps({"points": rows, "best": best, "figure": str(fig)}, indent=2))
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
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(params)
    ncol = 2
    nrow = (n + 1) // 2
    fig, axs = plt.subplots(nrow, ncol, figsize=(10, 3.0 * nrow), squeeze=False)
    for ax, pname in zip(axs.ravel(), params):
        sub = [r for r in rows if r["param"] == pname]
        for case in dict.fromkeys(r["case"] for r in sub):
            pts = [r for r in sub if r["case"] == case]
            xs = list(range(len(pts))) if isinstance(pts[0]["value"], str) else [r["value"] for r in pts]
            ax.plot(xs, [r["peak_roll_error_arcsec"] for r in pts], "o-", label=case)
            if isinstance(pts[0]["value"], str):
                ax.set_xticks(xs, [r["value"] for r in pts])
        ax.set_yscale("log")
        ax.set_title(pname, fontsize=9)
        ax.set_ylabel("peak roll err [arcsec]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axs.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
