"""Monte Carlo figures: the CDF of the peak roll error per case, and the peak error against each
dispersed parameter (matplotlib, Agg backend)."""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator, ScalarFormatter  # noqa: E402

PEAK = "peak_roll_error_arcsec"
SCATTER_MARKERS = ("o", "s", "^", "D", "v")


def cdf_figure(rows: Sequence[dict], cases: Sequence[str], path: Path, title: str | None = None) -> Path:
    from rwdither.tools.plots import line_styles, same_note, style
    fig, ax = plt.subplots(figsize=(8, 5))
    vals = {c: np.sort([r[PEAK] for r in rows if r["case"] == c]) for c in cases}
    vals = {c: v for c, v in vals.items() if v.size}
    styles = line_styles(vals)        # two identical cases (a design flown as two) stay visible
    for c, v in vals.items():
        p = np.arange(1, v.size + 1) / v.size
        ax.step(v, p, where="post", **style(styles[c], 1.5),
                label=f"{c} (median {np.median(v):.2f}, p95 {np.percentile(v, 95):.2f}, max {v.max():.2f})"
                      + same_note(styles[c]))
    ax.set_xscale("log")
    ax.axhline(0.95, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("peak roll error [arcsec] (log)")
    ax.set_ylabel("fraction of runs")
    n = max((sum(1 for r in rows if r["case"] == c) for c in cases), default=0)
    ax.set_title(title or f"Peak roll error over the crossing, {n} dispersed runs per case")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def param_figure(rows: Sequence[dict], cases: Sequence[str], params: Sequence[str], path: Path) -> Path:
    k = len(params)
    ncol = min(3, k)
    nrow = math.ceil(k / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
    peaks = {c: [r[PEAK] for r in rows if r["case"] == c] for c in cases}
    same = {c: next((o for o in cases[:j] if peaks[o] == peaks[c]), None) for j, c in enumerate(cases)}
    for a, p in zip(axes.flat, params, strict=False):
        for j, c in enumerate(cases):
            x = [r[p] for r in rows if r["case"] == c]
            y = [r[PEAK] for r in rows if r["case"] == c]
            # a marker of its own per case, hollow after the first: equal points stay visible
            a.scatter(x, y, s=8 if j == 0 else 14, alpha=0.6, marker=SCATTER_MARKERS[j % len(SCATTER_MARKERS)],
                      label=c + (f" (identical to {same[c]})" if same[c] else ""),
                      facecolors=None if j == 0 else "none", edgecolors=None if j == 0 else f"C{j}",
                      color=f"C{j}" if j == 0 else None)
        a.set_yscale("log")
        # at most four ticks, scaled (x 1e4 for beta1, x 1e-2 for beta2 and D, the factor at the
        # axis' end): five-digit or five-decimal labels of a 4-inch panel otherwise run together
        a.xaxis.set_major_locator(MaxNLocator(nbins=4))
        fmt = ScalarFormatter(useMathText=True)
        fmt.set_powerlimits((-2, 3))
        a.xaxis.set_major_formatter(fmt)
        a.set_xlabel(p)
        a.set_ylabel("peak roll error [arcsec]")
        a.grid(alpha=0.3, which="both")
    for a in list(axes.flat)[k:]:
        a.set_visible(False)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Peak roll error against each dispersed parameter")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)
