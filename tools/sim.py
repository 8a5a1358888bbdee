"""``rwdither sim [CONFIG]``: the paper's zero-crossing scenario (Figs. 5-7), the project's main job."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from rwdither.fsw import config as cfgmod

PAPER = {
    "uncompensated": {"peak_roll_error_arcsec": 61.0, "stuck_s": 30.0, "crossing_t_s": 620.0},
    "offset": {"peak_roll_error_arcsec": 3.6, "stuck_s": 10.0, "crossing_t_s": 620.0},
    "offset_dither": {"peak_roll_error_arcsec": 1.8, "stuck_s": 2.0, "crossing_t_s": 620.0},
    "offset_dither_fsw": None,
    "robust": None,                # beyond the paper: configs/robust.yaml, from `rwdither design`
}
PAPER_RATIOS = {"uncompensated_over_offset": 61.0 / 3.6, "uncompensated_over_offset_dither": 34.0,
                "offset_over_offset_dither": 2.0}


def register(sub) -> None:
    p = sub.add_parser("sim", help="run the paper's zero-crossing scenario (the main job)",
                       description="Fly the paper's spacecraft through a roll-wheel speed reversal with the "
                                   "flight code at its control rate, for each compensation case, and compare "
                                   "with the paper (Figs. 5-7).")
    p.add_argument("config", nargs="?", help="config YAML (default: the embedded paper scenario)")
    p.add_argument("--case", action="append", help="case to run (repeatable; default: all cases in the config)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable)")
    p.add_argument("--out", default="rwdither-out", help="output directory for figures and logs")
    p.add_argument("--log", help="telemetry log path (one case) or prefix (several cases)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--no-logs", action="store_true", help="skip the per-case telemetry logs in --out")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.set_defaults(func=main)


def ratios(metrics: dict) -> dict:
    def r(a, b):
        if a in metrics and b in metrics and metrics[b]["peak_roll_error_arcsec"] > 0:
            return metrics[a]["peak_roll_error_arcsec"] / metrics[b]["peak_roll_error_arcsec"]
        return None
    return {"uncompensated_over_offset": r("uncompensated", "offset"),
            "uncompensated_over_offset_dither": r("uncompensated", "offset_dither"),
            "offset_over_offset_dither": r("offset", "offset_dither")}


class Progress:
    """One status line on stderr (only when stderr is a terminal, else a few plain lines)."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.last = -1

    def __call__(self, done_s: float, total_s: float) -> None:
        pct = int(100 * done_s / total_s)
        if self.tty:
            sys.stderr.write(f"\r{self.label}: {done_s:7.0f}/{total_s:.0f} s simulated ({pct:3d} %) "
                             f"{time.monotonic() - self.t0:5.1f} s wall")
            if done_s >= total_s:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif pct // 25 != self.last // 25 or done_s >= total_s:
            self.last = pct
            print(f"{self.label}: {pct} % ({done_s:.0f}/{total_s:.0f} s simulated)", file=sys.stderr)


def log_path_for(args, out: Path, case: str, n_cases: int) -> Path | None:
    if args.log:
        p = Path(args.log)
        if n_cases == 1:
            return p
        return p.with_name(f"{p.stem}_{case}{p.suffix or '.csv'}")
    if args.no_logs:
        return None
    return out / f"{case}.log.csv"


def main(args) -> int:
    from rwdither.fsw.telemetry.events_log import EventLogWriter, events_path_for
    from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
    from rwdither.fsw.telemetry.recorder import LogSink, record_columns
    from rwdither.harness import simulation

    base = cfgmod.load(args.config)
    if args.config is None:
        from rwdither.tools.design import with_robust_case
        base = with_robust_case(base)      # the designed compensation beside the paper's cases
    if args.set:
        base = base.with_overrides(cfgmod.parse_set(args.set))
    cases = args.case or list(base.cases)
    if not cases:
        raise cfgmod.ConfigError("cases: the config defines no cases and none was named with --case")
    cfgs = [base.with_case(c) for c in cases]       # raises ConfigError naming an unknown case
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_sinks: list = []
    try:
        for c, name in zip(cfgs, cases):
            lp = log_path_for(args, out, name, len(cases))
            # every record reaches the kernel with one write (a killed run keeps all complete rows);
            # fsync, which only guards against power loss, every 1000 rows keeps the run fast
            if lp:
                w = TelemetryLogWriter(lp, make_meta(c, case=name, kind="sim"), record_columns(3),
                                       fsync_every=1000, overwrite=True)
                log_sinks.append(LogSink(w, 3, EventLogWriter(events_path_for(lp), overwrite=True)))
            else:
                log_sinks.append(None)
        t0 = time.monotonic()
        results = simulation.run(cfgs, progress=Progress(f"sim {'+'.join(cases)}"),
                                 sinks=[[s] if s else [] for s in log_sinks])
        wall = time.monotonic() - t0
    finally:
        for s in log_sinks:
            if s:
                s.close()
    writers = [s.writer for s in log_sinks if s]
    res = dict(zip(cases, results))
    metrics = {k: {kk: r.metrics[kk] for kk in ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s")}
               for k, r in res.items()}
    rat = ratios(metrics)
    figs = []
    if not args.no_plots:
        from rwdither.tools import plots
        for name, r in res.items():
            figs.append(str(plots.case_figure(r, name, out / f"{name}.png", PAPER.get(name))))
        figs.append(str(plots.comparison_figure(res, out / "comparison.png")))
        figs.append(str(plots.aliasing_figure(base, out / "dither_aliasing.png")))
    if args.json:
        print(json.dumps({"cases": metrics, "ratios": rat, "config_hash": base.hash, "wall_s": wall,
                          "figures": figs, "logs": [str(w.path) for w in writers],
                          "event_logs": [str(s.event_writer.path) for s in log_sinks if s]}, indent=2))
        return 0
    print(f"rwdither sim: {len(cases)} case(s), {base.scenario.duration_s:.0f} s simulated at "
          f"{base.controller.rate_hz:g} Hz in {wall:.1f} s wall (config {base.hash})")
    print()
    print(f"{'case':<20}{'peak roll err [arcsec]':>24}{'stuck [s]':>16}{'crossing [s]':>18}")
    print(f"{'':<20}{'ours':>12}{'paper':>12}{'ours':>8}{'paper':>8}{'ours':>9}{'paper':>9}")
    for name, m in metrics.items():
        p = PAPER.get(name) or {}
        f = lambda v, fmt: (fmt.format(v) if v is not None else "-")  # noqa: E731
        print(f"{name:<20}{m['peak_roll_error_arcsec']:>12.2f}{f(p.get('peak_roll_error_arcsec'), '{:.1f}'):>12}"
              f"{m['stuck_s']:>8.1f}{f(p.get('stuck_s'), '{:.0f}'):>8}"
              f"{m['crossing_t_s']:>9.1f}{f(p.get('crossing_t_s'), '{:.0f}'):>9}")
    print()
    print(f"{'ratio':<36}{'ours':>10}{'paper':>10}")
    for k, v in rat.items():
        print(f"{k:<36}{(f'{v:.1f}' if v is not None else '-'):>10}{PAPER_RATIOS[k]:>10.1f}")
    print()
    if figs:
        print("figures: " + ", ".join(figs))
    logs = [str(w.path) for w in writers]
    if logs:
        print("telemetry logs: " + ", ".join(logs))
    print("Where and why these differ from the paper: docs/physics.md")
    return 0
