"""Figures (matplotlib, Agg backend): the paper's Figs. 5-7 layout for each case and a comparison."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rwdither.fsw.units import ARCSEC_PER_RAD as ARCSEC, RPM_PER_RAD_S as RPM  # noqa: E402


def case_figure(r, name: str, path: Path, paper: dict | None = None, span_s: float = 300.0) -> Path:
    """Four panels as in the paper's Figs. 5-7: (a) attitude, (b) body rates, (c) wheel speeds,
    (d) modal displacement, over the whole run, with an inset-free zoom band around the crossing."""
    m = r.metrics
    t = r.t_s
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    lab = ["yaw x", "roll y", "pitch z"]
    for j in range(3):
        ax[0].plot(t, r.att_err_rad[:, j] * ARCSEC, lw=1, label=lab[j])
    ax[0].set_ylabel("attitude error [arcsec]")
    wl = r.config.vehicle.orbit_rate_rad_s
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j in (2, 0, 1):      # pitch first and faint: its wheel sits at zero, dithered the whole run
        ref = wl if j == 2 else 0.0
        ax[1].plot(t, (r.body_rate_rad_s[:, j] - ref) * 1e6, lw=1, label=lab[j], color=colors[j],
                   alpha=0.35 if j == 2 else 1.0, zorder=1 if j == 2 else 2)
    ax[1].set_ylabel("body rate - LVLH rate [urad/s]")
    ax[1].legend(loc="upper right", fontsize=8)
    for j in range(3):
        ax[2].plot(t, r.wheel_rate_mean_rad_s[:, j] * RPM, lw=1, label=f"wheel {lab[j]}")
    ax[2].set_ylabel("wheel speed [rpm]")
    ax[3].plot(t, r.modal, lw=1, color="k")
    ax[3].set_ylabel("modal coord. [sqrt(kg m^2)]")
    ax[3].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.axvline(m["crossing_t_s"], color="r", lw=0.8, ls=":")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[2].legend(loc="upper right", fontsize=8)
    title = (f"{name}: peak roll error {m['peak_roll_error_arcsec']:.2f} arcsec, roll wheel stuck "
             f"{m['stuck_s']:.1f} s, crossing at {m['crossing_t_s']:.0f} s")
    if paper:
        title += f"\npaper: {paper['peak_roll_error_arcsec']} arcsec, stuck ~{paper['stuck_s']} s"
    fig.suptitle(title, fontsize=10)
    # zoomed roll panel to the right
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    zoom = path.with_name(path.stem + "_zoom.png")
    _zoom_figure(r, name, zoom, span_s)
    return path


def _zoom_figure(r, name: str, path: Path, span_s: float) -> None:
    m = r.metrics
    t = r.t_s
    sel = (t > m["crossing_t_s"] - span_s / 3) & (t < m["crossing_t_s"] + 2 * span_s / 3)
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    ax[0].plot(t[sel], r.att_err_rad[sel, 1] * ARCSEC, color="C1")
    ax[0].set_ylabel("roll error [arcsec]")
    ax[1].plot(t[sel], r.wheel_rate_mean_rad_s[sel, 1], color="C1", label="true (period mean)")
    lsb = r.config.tach_format().lsb_rad_s
    ax[1].axhspan(-lsb, lsb, color="0.85", label="tach reads 0")
    ax[1].set_ylabel("roll wheel rate [rad/s]")
    ax[1].legend(fontsize=8)
    ax[2].plot(t[sel], r.cmd_torque_nm[sel, 1] * 1e3, color="C2", lw=0.8, label="command")
    ax[2].plot(t[sel], -r.reaction_torque_mean_nm[sel, 1] * 1e3, color="k", lw=0.8, label="-T_r (period mean)")
    ax[2].set_ylabel("roll wheel torque [mN-m]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(f"{name}: around the roll wheel crossing", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def comparison_figure(results: dict, path: Path, span_s: float = 300.0) -> Path:
    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    tc = np.mean([r.metrics["crossing_t_s"] for r in results.values()])
    for name, r in results.items():
        sel = (r.t_s > tc - span_s / 3) & (r.t_s < tc + 2 * span_s / 3)
        lw = 2.0 if name == "robust" else 1.0      # the designed compensation (rwdither design)
        ax[0].plot(r.t_s[sel], r.att_err_rad[sel, 1] * ARCSEC, lw=lw,
                   label=f"{name} ({r.metrics['peak_roll_error_arcsec']:.2f}\")")
        ax[1].plot(r.t_s[sel], r.wheel_rate_mean_rad_s[sel, 1], lw=lw, label=name)
    ax[0].set_ylabel("roll error [arcsec]")
    ax[0].set_yscale("symlog", linthresh=1.0)
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("roll wheel rate [rad/s]")
    ax[1].set_xlabel("time [s]")
    ax[1].axhline(0, color="k", lw=0.5)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle("Roll wheel zero crossing: all cases", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def aliasing_figure(cfg, path: Path) -> Path:
    """What a 2-5 Hz flight computer makes of the dither: the continuous C2 sin(gamma t) of the drive
    electronics against the same signal sampled and held at 5 Hz and 2 Hz, in time and in frequency."""
    c = cfg.compensation
    amp, gamma = c.dither_amplitude_nm, c.dither_freq_rad_s
    rest = cfg.wheel.rest_frequency_rad_s
    dt = 2e-3
    t = np.arange(0.0, 100.0, dt)
    cont = amp * np.sin(gamma * t)
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5))
    sel = t < 4.0
    ax[0].plot(t[sel], cont[sel] * 1e3, "k", lw=1, label=f"electronics: continuous, {gamma:g} rad/s")
    spectra = [("electronics", cont, "k")]
    for hz, col in ((5.0, "C0"), (2.0, "C3")):
        held = amp * np.sin(gamma * np.floor(t * hz) / hz)
        alias = abs(gamma - round(gamma / (2 * np.pi * hz)) * 2 * np.pi * hz)
        ax[0].step(t[sel], held[sel] * 1e3, where="post", color=col, lw=1,
                   label=f"fsw at {hz:g} Hz, held (alias at {alias:.1f} rad/s)")
        spectra.append((f"fsw {hz:g} Hz", held, col))
    ax[0].set_xlabel("time [s]")
    ax[0].set_ylabel("dither torque [mN-m]")
    ax[0].legend(fontsize=8, loc="upper right")
    f = np.fft.rfftfreq(len(t), dt) * 2 * np.pi
    band = f <= 40.0
    for name, x, col in spectra:
        a = np.abs(np.fft.rfft(x)) * 2 / len(x)
        ax[1].semilogy(f[band], a[band] * 1e3 + 1e-9, color=col, lw=0.8, label=name)
    ax[1].axvline(rest, color="C2", ls="--", lw=1, label=f"rest frequency {rest:.2f} rad/s")
    ax[1].set_xlim(0, 40)
    ax[1].set_ylim(1e-4, 2 * amp * 1e3)
    ax[1].set_xlabel("frequency [rad/s]")
    ax[1].set_ylabel("amplitude [mN-m]")
    ax[1].legend(fontsize=8)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle("Dither synthesized by the flight computer aliases below the rest frequency at 2 Hz", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
