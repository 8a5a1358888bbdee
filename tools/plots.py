"""Figures (matplotlib, Agg backend): the paper's Figs. 5-7 layout for each case and a comparison."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rwdither.fsw.units import ARCSEC_PER_RAD as ARCSEC  # noqa: E402
from rwdither.fsw.units import RPM_PER_RAD_S as RPM

# The first ~150 s of every run is the controller trimming the wheels' friction at 200 rpm from a
# zero integrator (docs/physics.md, "Start-up transient"); the figures start after it.
SETTLE_S = 200.0
ROLL = 1


def crossing_marks(r) -> dict:
    """The crossing as the metrics define it (``crossing_t_s``: when the roll wheel reaches zero, the
    first period mean at or past zero; analysis.metrics.zero_crossing) and the stuck interval (its
    longest in-band interval, ``analysis.metrics.stuck_interval``; (t, t) when there is none)."""
    from rwdither.analysis.metrics import stuck_interval
    m = r.metrics
    band = stuck_interval(r.t_s, r.wheel_rate_mean_rad_s[:, ROLL])
    tc = m["crossing_t_s"]
    return {"reach_t_s": tc, "stuck": band if band is not None else (tc, tc)}


def _mark(ax, marks, label: bool = False) -> None:
    a, b = marks["stuck"]
    if b > a:
        ax.axvspan(a, b, color="r", alpha=0.12, lw=0, label="roll wheel stuck" if label else None)
    if marks["reach_t_s"] is not None:
        ax.axvline(marks["reach_t_s"], color="r", lw=0.8, ls=":",
                   label="crossing (roll wheel reaches zero)" if label else None)


#: the sim's PNGs: zlib level 3 instead of PIL's 6, the same pixels in files ~3 % larger, the
#: compression 40 % cheaper (it was an eighth of the figures' time)
PNG = {"compress_level": 3}

LINESTYLES = ("-", "--", "-.", ":")
MARKERS = ("o", "s", "^", "v", "D", "x")


def line_styles(series: dict, n_points: int | None = None) -> dict[str, dict]:
    """Per curve name, plot keywords that keep curves apart where they overlap: a line style of
    its own, and for a curve that lies on an earlier one (within 1 % of its range everywhere) a
    marker every ~40 points, staggered so the markers of two equal curves never land on one
    another; ``same_as``: the first earlier curve whose data is identical (``series`` maps each
    name to its data, any array shape), None when there is none.
    ``n_points``: the points each curve draws (default: the data's first dimension). The curve
    underneath an overlapping one is drawn wide and pale. Pass ``style(st, lw)`` to ``plot``."""
    out: dict[str, dict] = {}
    names = list(series)
    for k, name in enumerate(names):
        x = np.asarray(series[name])
        same = next((o for o in names[:k] if np.array_equal(np.asarray(series[o]), x)), None)
        st: dict = {"ls": LINESTYLES[k % len(LINESTYLES)], "same_as": same, "lw_factor": 1.0}
        under = [o for o in names[:k] if _overlaps(np.asarray(series[o]), x)]
        for o in under:               # the curve underneath: wide and pale, seen around the one on top
            out[o].update(lw_factor=2.5, alpha=0.5)
        if under:
            n = max(1, (n_points if n_points is not None else (x.shape[0] if x.ndim else 1)) // 40)
            st.update(marker=MARKERS[(k - 1) % len(MARKERS)], ms=3.5, mfc="none",
                      markevery=(min(n - 1, (k - 1) * max(1, n // 3)), n))
        out[name] = st
    return out


def _overlaps(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether curve(s) ``b`` lie on ``a`` within 1 % of their range (each row of 2-D data apart)."""
    if a.shape != b.shape or not a.size:
        return False
    for ra, rb in zip(np.atleast_2d(a), np.atleast_2d(b), strict=True):
        span = float(np.ptp(np.concatenate([ra, rb])))
        if np.any(np.abs(ra - rb) > 0.01 * span):
            return False
    return True


def style(st: dict, lw: float = 1.0) -> dict:
    """``line_styles`` keywords for ``plot``, ``lw`` the line width the curve would have alone."""
    return {**{k: v for k, v in st.items() if k not in ("same_as", "lw_factor")}, "lw": lw * st["lw_factor"]}


def same_note(st: dict) -> str:
    """" (identical to X)" for a curve whose data is another's, else ""."""
    return f" (identical to {st['same_as']})" if st.get("same_as") else ""


#: how long ``render`` waits for the child's share after drawing its own (the sim's take seconds)
_CHILD_TIMEOUT_S = 300.0


def render(tasks: list, workers: int | None = None, first: tuple | None = None) -> list:
    """Draw figures, each task ``(cost, function, args)``, on up to ``workers`` processes (default:
    two where the machine has two cores, on Linux; figures are CPU-bound and the GIL keeps threads
    from helping) -> each task's return value, in order.

    The tasks are split by cost (largest first, each to the lighter side); one forked child draws
    its share while this process draws the rest. A child that fails, is killed or hangs (no answer
    within ``_CHILD_TIMEOUT_S`` of this process finishing its own share) leaves its share to this
    process, so an error surfaces here, with its traceback, as in a serial run.

    ``first``: ``(cost, function)``, other work of this process (``rwdither sim``'s logs), called
    with no arguments once the child is drawing and before this process's own share; its cost
    counts on this side of the split, and an error it raises ends the child and comes out here."""
    import gc
    import multiprocessing as mp
    import os
    import sys

    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    # fork only where it is safe with the libraries loaded (not macOS: its system frameworks abort
    # in a forked child); elsewhere the figures are drawn here, one after another
    if workers < 2 or len(tasks) < 2 or not sys.platform.startswith("linux"):
        if first is not None:
            first[1]()
        return [fn(*args) for _, fn, args in tasks]
    order = sorted(range(len(tasks)), key=lambda k: -tasks[k][0])
    mine: list[int] = []
    theirs: list[int] = []
    load = [first[0] if first is not None else 0.0, 0.0]
    for k in order:
        side = 0 if load[0] <= load[1] else 1
        (mine if side == 0 else theirs).append(k)
        load[side] += tasks[k][0]
    out: list = [None] * len(tasks)
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_render_share, args=(tasks, theirs, send), daemon=True)
    # the objects this process holds (the run's, the libraries') are left out of the collector's
    # passes while both draw: the child copies fewer of their pages, both sides' passes are shorter
    thaw = gc.get_freeze_count() == 0
    gc.freeze()
    try:
        child.start()
    except BaseException:
        if thaw:
            gc.unfreeze()
        raise
    send.close()
    done: dict = {}                 # bound before anything can interrupt: the finally below reads it
    try:
        if first is not None:
            first[1]()
        for k in mine:
            out[k] = tasks[k][1](*tasks[k][2])
        try:
            # {task: return value}, once the child is through; a child that failed or was killed
            # closes the pipe (EOFError), one that hangs is given up on
            if recv.poll(_CHILD_TIMEOUT_S):
                done = recv.recv()
        except EOFError:
            pass
    finally:
        # every way out (Ctrl-C or a stop signal while this process draws included): the child
        # is killed unless it answered, and reaped
        recv.close()
        if child.is_alive() and not done:
            child.kill()            # SIGKILL: a handler the child inherited cannot keep it alive
        child.join()
        if thaw:
            gc.unfreeze()
    for k in theirs:
        out[k] = done[k] if k in done else tasks[k][1](*tasks[k][2])
    return out


def _render_share(tasks: list, share: list[int], send) -> None:
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)     # Ctrl-C: the parent reports it, not the child
    for s in (signal.SIGTERM, signal.SIGHUP):          # nor the parent's stop handlers: the child just ends
        signal.signal(s, signal.SIG_DFL)
    try:
        done = {k: tasks[k][1](*tasks[k][2]) for k in share}
    except Exception:
        return            # nothing sent: the parent draws this share again and reports the error
    send.send(done)
    send.close()


def _layout(fig, top: float, hspace: float = 0.12) -> None:
    """A fixed layout for the sim's figures (9 in wide, stacked panels, a suptitle): tight_layout
    draws each figure once more to measure it, a third of the figure phase of ``rwdither sim``."""
    fig.subplots_adjust(left=0.115, right=0.98, bottom=0.055 * 10.5 / fig.get_figheight(), top=top,
                        hspace=hspace)


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    from rwdither.analysis.metrics import moving_average
    return moving_average(x, n)


def case_figure(r, name: str, path: Path, paper: dict | None = None, span_s: float = 300.0,
                settle_s: float = SETTLE_S, command_nm: np.ndarray | None = None,
                command_label: str = "flight command") -> list[Path]:
    """Four panels as in the paper's Figs. 5-7: (a) attitude, (b) body rates, (c) wheel speeds,
    (d) modal displacement, from ``settle_s`` on (the start-up transient before it is explained in
    docs/physics.md), and a zoom on the crossing (``<name>_zoom.png``) -> both paths.

    ``command_nm``: the roll wheel's command to draw in the zoom (default: the result's command)."""
    m = r.metrics
    t = r.t_s
    sel = t >= min(settle_s, t[0] + 0.5 * (t[-1] - t[0]))     # a short (bench) run is shown whole
    marks = crossing_marks(r)
    series = m.get("adaptive_series")          # the roll wheel's in-flight estimates (compensation.adaptive)
    fig, ax = plt.subplots(4 if series is None else 5, 1, figsize=(9, 10.5 if series is None else 12.5), sharex=True)
    lab = ["yaw x", "roll y", "pitch z"]
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j in range(3):
        ax[0].plot(t[sel], r.att_err_rad[sel, j] * ARCSEC, lw=1, label=lab[j], color=colors[j])
    ax[0].set_ylabel("attitude error [arcsec]")
    wl = r.config.vehicle.orbit_rate_rad_s
    period = t[1] - t[0] if len(t) > 1 else 1.0
    n_avg = max(1, int(round(5.0 / period)))
    for j in range(3):
        ref = wl if j == 2 else 0.0
        x = (r.body_rate_rad_s[:, j] - ref) * 1e6
        if j == 2:
            # the pitch wheel sits at zero, dithered the whole run: its ripple would hide the
            # other axes; drawn as its 5 s mean, the ripple's size in the legend
            xm = _moving_mean(x, n_avg)
            ripple = float(np.max(np.abs(x[sel] - xm[sel]))) if sel.any() else 0.0
            ax[1].plot(t[sel], xm[sel], lw=1, color=colors[j],
                       label=f"pitch z (5 s mean; ripple +/-{ripple:.2f} removed)")
        else:
            ax[1].plot(t[sel], x[sel], lw=1, color=colors[j], label=lab[j])
    ax[1].set_ylabel("body rate - LVLH rate [urad/s]")
    for j in range(3):
        ax[2].plot(t[sel], r.wheel_rate_mean_rad_s[sel, j] * RPM, lw=1, label=f"wheel {lab[j]}", color=colors[j])
    ax[2].set_ylabel("wheel speed [rpm]")
    ax[3].plot(t[sel], r.modal[sel], lw=1, color="k")
    ax[3].set_ylabel("modal coord. [sqrt(kg m^2)]")
    ax[-1].set_xlabel("time [s]")
    if series is not None:
        adaptive_panel(ax[4], r, series, sel)
    if t[-1] - t[0] > 1000.0:
        ax[3].text(0.01, 0.97, "away from the crossing: the yaw wheel's tach ripple sweeping through the "
                   "0.25 rad/s mode (docs/physics.md)", transform=ax[3].transAxes, fontsize=7, va="top")
    for k, a in enumerate(ax):
        a.grid(alpha=0.3)
        _mark(a, marks, label=k == 2)
    for a in ax[:3]:
        a.legend(loc="upper right", fontsize=7)
    if not sel[0]:
        ax[0].set_title(f"from t = {t[sel][0]:.0f} s (the start-up transient before it: docs/physics.md)",
                        fontsize=8, loc="left")
    reach = marks["reach_t_s"]
    title = (f"{name}: peak roll error {m['peak_roll_error_arcsec']:.2f} arcsec, roll wheel stuck "
             f"{m['stuck_s']:.1f} s" + (f", crossing (reaches zero) at {reach:.1f} s" if reach is not None else ""))
    if paper:
        title += f"\npaper: {paper['peak_roll_error_arcsec']} arcsec, stuck ~{paper['stuck_s']} s"
    fig.suptitle(title, fontsize=10)
    _layout(fig, top=(0.925 if paper else 0.945) + (0.012 if series is not None else 0.0))
    fig.savefig(path, dpi=90, pil_kwargs=PNG)
    plt.close(fig)
    zoom = path.with_name(path.stem + "_zoom.png")
    _zoom_figure(r, name, zoom, span_s, marks, command_nm, command_label)
    return [path, zoom]


def adaptive_panel(ax, r, series: np.ndarray, sel: np.ndarray) -> None:
    """The roll wheel's in-flight estimates of beta2 and D against the simulated wheel's (drifting)
    truth, in percent, with their 1-sigma as bands (telemetry ``adapt_*_1``; docs/adaptive.md)."""
    from rwdither.harness.simulation import true_friction
    t = r.t_s
    b2, d = true_friction(r.config, t)
    for k, (truth, name, col) in enumerate(((b2, "beta2", "C0"), (d, "D", "C3"))):
        est, sd = series[:, k], series[:, k + 2]
        err = (est / truth - 1.0) * 100.0
        band = sd / truth * 100.0
        ax.plot(t[sel], err[sel], lw=1, color=col, label=f"{name} estimate - truth")
        ax.fill_between(t[sel], (err - band)[sel], (err + band)[sel], color=col, alpha=0.15, lw=0,
                        label=f"{name} +/- 1 sigma")
    lo = min(-2.0, float(np.nanmin((series[:, 0] / b2 - 1.0)[sel] * 100.0)) - 0.5)
    hi = max(2.0, float(np.nanmax((series[:, 0] / b2 - 1.0)[sel] * 100.0)) + 0.5)
    ax.set_ylim(max(lo, -10.0), min(hi, 10.0))
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("roll wheel estimate\nerror [%]")
    ax.legend(loc="upper right", fontsize=7, ncol=2)


def _zoom_figure(r, name: str, path: Path, span_s: float, marks: dict, command_nm=None,
                 command_label: str = "flight command") -> None:
    m = r.metrics
    t = r.t_s
    tc = marks["reach_t_s"] if marks["reach_t_s"] is not None else m["crossing_t_s"]
    sel = (t > tc - span_s / 3) & (t < tc + 2 * span_s / 3)
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    ax[0].plot(t[sel], r.att_err_rad[sel, ROLL] * ARCSEC, color="C1")
    ax[0].set_ylabel("roll error [arcsec]")
    ax[1].plot(t[sel], r.wheel_rate_mean_rad_s[sel, ROLL], color="C1", label="true (period mean)")
    lsb = r.config.tach_format().lsb_rad_s
    ax[1].axhspan(-lsb, lsb, color="0.85", label="tach reads 0")
    ax[1].set_ylabel("roll wheel rate [rad/s]")
    cmd = r.cmd_torque_nm[:, ROLL] if command_nm is None else np.asarray(command_nm)
    ax[2].plot(t[sel], cmd[sel] * 1e3, color="C2", lw=0.8, label=command_label, zorder=3)
    ax[2].plot(t[sel], -r.reaction_torque_mean_nm[sel, ROLL] * 1e3, color="k", lw=0.8,
               label="-T_r (period mean)", zorder=2)
    ax[2].set_ylabel("roll wheel torque [mN-m]")
    ax[2].set_xlabel("time [s]")
    for k, a in enumerate(ax):
        a.grid(alpha=0.3)
        _mark(a, marks, label=k == 1)
    ax[1].legend(fontsize=8, loc="upper right")
    ax[2].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"{name}: around the roll wheel crossing (stuck {m['stuck_s']:.1f} s)", fontsize=10)
    _layout(fig, top=0.94)
    fig.savefig(path, dpi=90, pil_kwargs=PNG)
    plt.close(fig)


def comparison_figure(results: dict, path: Path, span_s: float = 300.0) -> Path:
    """Roll error and roll wheel rate of every case around the crossing, on linear axes (the
    uncompensated case on its own panel: its scale would flatten the others)."""
    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    reach = [crossing_marks(r)["reach_t_s"] for r in results.values()]
    tc = float(np.mean([x for x in reach if x is not None] or
                       [r.metrics["crossing_t_s"] for r in results.values()]))
    # a case identical to another (a designed config's offset_dither is its robust) stays visible
    first = next(iter(results.values()))
    styles = line_styles({name: np.stack([r.att_err_rad[:, ROLL], r.wheel_rate_mean_rad_s[:, ROLL]])
                          for name, r in results.items()},
                         n_points=int(((first.t_s > tc - span_s / 3) & (first.t_s < tc + 2 * span_s / 3)).sum()))
    for k, (name, r) in enumerate(results.items()):
        col = f"C{k}"                               # one colour per case in every panel
        sel = (r.t_s > tc - span_s / 3) & (r.t_s < tc + 2 * span_s / 3)
        lw = 2.0 if name in ("robust", "adaptive") else 1.0      # the designed compensation, and it learning
        st = styles[name]
        lbl = (f"{name} (peak {r.metrics['peak_roll_error_arcsec']:.2f}\", stuck {r.metrics['stuck_s']:.1f} s)"
               + same_note(st))
        a = ax[0] if name == "uncompensated" else ax[1]
        a.plot(r.t_s[sel], r.att_err_rad[sel, ROLL] * ARCSEC, color=col, label=lbl, **style(st, lw))
        ax[2].plot(r.t_s[sel], r.wheel_rate_mean_rad_s[sel, ROLL], color=col, label=name + same_note(st),
                   **style(st, lw))
    ax[0].set_ylabel("roll error [arcsec]")
    ax[1].set_ylabel("roll error [arcsec]")
    ax[0].set_title("uncompensated", fontsize=9, loc="left")
    ax[1].set_title("compensated (note the scale)", fontsize=9, loc="left")
    ax[2].set_ylabel("roll wheel rate [rad/s]")
    ax[2].set_xlabel("time [s]")
    ax[2].axhline(0, color="k", lw=0.5)
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8, loc="lower right")
    fig.suptitle("Roll wheel zero crossing: all cases", fontsize=10)
    _layout(fig, top=0.94)
    fig.savefig(path, dpi=90, pil_kwargs=PNG)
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
    _layout(fig, top=0.93, hspace=0.3)
    fig.savefig(path, dpi=90, pil_kwargs=PNG)
    plt.close(fig)
    return path
