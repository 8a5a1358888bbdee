"""The figures of docs/adaptive.md: the in-flight estimates on three wheels, and the Monte Carlo results.

    python3 benchmarks/adaptive_figures.py [--mc-wheel DIR] [--mc-drift DIR] [--out docs/figures]

``--mc-wheel`` / ``--mc-drift``: the ``--out`` directories of
``rwdither montecarlo --case adaptive --case robust --n 500 --seed 1 --dispersions wheel`` (and
``drift``); without them only the estimates figure is drawn.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rwdither.fsw import config  # noqa: E402
from rwdither.fsw.telemetry.recorder import ColumnSink  # noqa: E402
from rwdither.harness import montecarlo as mc  # noqa: E402
from rwdither.harness.simulation import run, true_friction  # noqa: E402

WHEELS = {
    "the paper's wheel": {},
    "beta2 -20 %, D +20 %": {"wheel": {"beta2_nm": 0.0112, "viscous_nm_s_rad": 0.0108}},
    "ageing: beta2 +30 %, D -30 % over the run": {"wheel": {"beta2_drift": 0.3, "viscous_drift": -0.3}},
}


def estimates_figure(path: Path) -> Path:
    base = config.load().with_case("adaptive")
    cfgs = [base.with_overrides(o) for o in WHEELS.values()]
    sinks = [ColumnSink(3) for _ in cfgs]
    results = run(cfgs, sinks=[[s] for s in sinks])
    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for k, (name, r, s) in enumerate(zip(WHEELS, results, sinks, strict=True)):
        c = s.column_lists(["adapt_coulomb_nm_1", "adapt_viscous_nm_s_rad_1", "adapt_coulomb_sd_nm_1"])
        b2, d = true_friction(r.config, r.t_s)
        est_b2 = np.asarray(c["adapt_coulomb_nm_1"])
        est_d = np.asarray(c["adapt_viscous_nm_s_rad_1"])
        col = f"C{k}"
        ax[0].plot(r.t_s, est_b2 * 1e3, color=col, lw=1.2, label=f"{name}: estimate")
        ax[0].plot(r.t_s, b2 * 1e3, color=col, lw=0.8, ls="--", label="truth")
        ax[1].plot(r.t_s, (est_b2 / b2 - 1) * 100, color=col, lw=1.0,
                   label=f"{name} (peak roll error {r.metrics['peak_roll_error_arcsec']:.2f}\")")
        ax[1].fill_between(r.t_s, -np.asarray(c["adapt_coulomb_sd_nm_1"]) / b2 * 100,
                           np.asarray(c["adapt_coulomb_sd_nm_1"]) / b2 * 100, color=col, alpha=0.08, lw=0)
        ax[2].plot(r.t_s, (est_d / d - 1) * 100, color=col, lw=1.0, label=name)
    tc = results[0].metrics["crossing_t_s"]
    for a in ax:
        a.axvline(tc, color="r", ls=":", lw=0.8)
        a.grid(alpha=0.3)
    ax[0].set_ylabel("roll wheel beta2 [mN-m]")
    ax[1].set_ylabel("beta2 estimate error [%]\n(band: its 1-sigma)")
    ax[1].set_ylim(-6, 6)
    ax[2].set_ylabel("D estimate error [%]")
    ax[2].set_ylim(-3, 3)
    ax[2].set_xlabel("time [s] (dotted: the roll wheel's crossing)")
    ax[0].legend(fontsize=7, ncol=2, loc="upper left")
    ax[1].legend(fontsize=7, loc="upper right")
    fig.suptitle("In-flight friction estimates of the roll wheel (case adaptive): frozen through the zero "
                 "crossing", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def montecarlo_figure(dirs: dict[str, Path], path: Path) -> Path:
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    for k, (name, d) in enumerate(dirs.items()):
        rows = mc.read_table(d / "montecarlo.csv")
        for case, ls in (("robust", "--"), ("adaptive", "-")):
            x = np.sort([r["peak_roll_error_arcsec"] for r in rows if r["case"] == case])
            ax[0].semilogx(x, np.arange(1, len(x) + 1) / len(x), color=f"C{k}", ls=ls,
                           label=f"{case}, set {name} (p95 {np.percentile(x, 95):.2f}\")")
        for key, ls in (("adapt_coulomb_err_at_crossing", "-"), ("adapt_viscous_err_at_crossing", ":")):
            e = np.sort([abs(r[key]) * 100 for r in rows if r["case"] == "adaptive"])
            what = "beta2" if "coulomb" in key else "D"
            ax[1].semilogx(e, np.arange(1, len(e) + 1) / len(e), color=f"C{k}", ls=ls,
                           label=f"{what}, set {name} (p95 {np.percentile(e, 95):.2f} %)")
    ax[0].axvline(1.8, color="k", lw=0.6, ls=":")
    ax[0].set_xlabel("peak roll error [arcsec]")
    ax[0].set_ylabel("fraction of runs")
    ax[1].axvline(2.0, color="k", lw=0.6, ls=":")
    ax[1].set_xlabel("|estimate - truth| at the crossing [%]")
    for a in ax:
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=7, loc="lower right")
    fig.suptitle("500 dispersed wheels per set (seed 1): robust against adaptive, and the estimates at the "
                 "crossing", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mc-wheel", type=Path)
    ap.add_argument("--mc-drift", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    a = ap.parse_args()
    print(estimates_figure(a.out / "adaptive_estimates.png"))
    dirs = {k: v for k, v in (("wheel", a.mc_wheel), ("drift", a.mc_drift)) if v is not None}
    if dirs:
        print(montecarlo_figure(dirs, a.out / "adaptive_montecarlo.png"))


if __name__ == "__main__":
    main()
