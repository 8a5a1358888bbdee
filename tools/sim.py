"""``rwdither sim [CONFIG]``: the paper's zero-crossing scenario (Figs. 5-7), the project's main job."""
from __future__ import annotations

import json
import signal
import sys
import time
from contextlib import nullcontext
from pathlib import Path

from rwdither.fsw import config as cfgmod
from rwdither.tools.signals import deferred, own_children, signal_name, stop_signals

PAPER = {
    "uncompensated": {"peak_roll_error_arcsec": 61.0, "stuck_s": 30.0, "crossing_t_s": 620.0},
    "offset": {"peak_roll_error_arcsec": 3.6, "stuck_s": 10.0, "crossing_t_s": 620.0},
    "offset_dither": {"peak_roll_error_arcsec": 1.8, "stuck_s": 2.0, "crossing_t_s": 620.0},
    "offset_dither_fsw": None,
    "robust": None,                # beyond the paper: configs/robust.yaml, from `rwdither design`
    "adaptive": None,              # beyond the paper: robust's design with beta2 and D learned in flight
}
#: what writing one held log row costs against the figures (``plots.render``'s task costs: a case's two
#: figures are 2.0, ~0.5 s on one core): 45,000 rows, six cases' logs, ~1.2 s
LOG_COST_PER_ROW = 1e-4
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
    p.add_argument("--log", help="telemetry log path (one case); several cases log beside it with the case "
                                 "before the suffix (run.log.csv -> run_offset.log.csv, ...); an existing file "
                                 "is refused unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing files named by --log (the default logs in --out are always replaced)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--no-logs", action="store_true",
                   help="skip the per-case telemetry logs in --out (~6 MB per case)")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.set_defaults(func=main, quick_exit=True)     # every file closed when it returns (cli._quick_exit)


def ratios(metrics: dict) -> dict:
    def r(a, b):
        if a in metrics and b in metrics and metrics[b]["peak_roll_error_arcsec"] > 0:
            return metrics[a]["peak_roll_error_arcsec"] / metrics[b]["peak_roll_error_arcsec"]
        return None
    return {"uncompensated_over_offset": r("uncompensated", "offset"),
            "uncompensated_over_offset_dither": r("uncompensated", "offset_dither"),
            "offset_over_offset_dither": r("offset", "offset_dither")}


def paper_row(name: str, cfg: cfgmod.Config) -> dict | None:
    """The paper's numbers for case ``name``, only when ``cfg`` (the case applied) is the paper's own
    scenario for it: a designed or edited config (another wheel, ``--set``) is not the paper's row."""
    row = PAPER.get(name)
    if not row or name not in cfgmod.load().cases:
        return None
    paper = cfgmod.load().with_case(name)

    def core(c: cfgmod.Config) -> str:
        return cfgmod.config_hash({k: v for k, v in c.raw.items() if k != "cases"})
    return row if core(cfg) == core(paper) else None


def log_path_for(args, out: Path, case: str, n_cases: int) -> Path | None:
    """``--log PATH``: one case logs at PATH; several cases log beside it, the case before the
    suffix: ``run.log.csv`` -> ``run_<case>.log.csv``, ``run.csv`` (or ``run``) -> ``run_<case>.csv``."""
    if args.log:
        p = Path(args.log)
        if n_cases == 1:
            return p
        if p.name.lower().endswith(".log.csv"):
            return p.with_name(f"{p.name[:-len('.log.csv')]}_{case}{p.name[-len('.log.csv'):]}")
        return p.with_name(f"{p.stem}_{case}{p.suffix or '.csv'}")
    if args.no_logs:
        return None
    return out / f"{case}.log.csv"


class ImportWhileFlying:
    """Imports ``module`` in a thread while the compiled kernel ``kernel`` flies (it runs without the
    GIL): the thread waits for the kernel to be loaded (its first compiled signature: loading it
    holds the GIL and imports numba's own modules), then imports. ``join()`` before forking (a fork
    must not copy an import in progress); a failed import is left to the code that needs the module,
    which imports it again and gets the error there."""

    def __init__(self, module: str, kernel) -> None:
        import threading
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(module, kernel), daemon=True,
                                       name=f"import {module}")
        self.thread.start()

    def _run(self, module: str, kernel) -> None:
        import importlib
        loaded = lambda: bool(getattr(kernel, "signatures", True))  # noqa: E731 (no signatures: not compiled)
        while not loaded() and not self._stop.wait(0.005):
            pass
        if not loaded():
            return                        # stopped before the kernel was loaded
        try:
            importlib.import_module(module)
        except BaseException:             # raised again where the module is imported
            pass

    def join(self) -> None:
        """Stop waiting for the kernel; wait for the import to end (none if the kernel never loaded)."""
        self.cancel()
        self.thread.join()

    def cancel(self) -> None:
        """Stop waiting for the kernel (an import under way ends in its own time)."""
        self._stop.set()


def main(args) -> int:
    from rwdither.backends.population_log import HeldRows, held_rows
    from rwdither.fsw.telemetry.checkpoints import CheckpointWriter, checkpoints_path_for
    from rwdither.fsw.telemetry.events_log import EventLogWriter, events_path_for
    from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
    from rwdither.fsw.telemetry.recorder import LogSink, record_columns
    from rwdither.harness import simulation
    from rwdither.tools import cli
    from rwdither.tools.cliutil import input_file, out_dir, output_file
    from rwdither.tools.progress import Progress

    input_file(args.config, "config")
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
    out = out_dir(args.out)
    # an explicit --log is refused if it exists (unless --overwrite); the default logs in --out are
    # this command's own and are replaced; neither may be the config file itself
    targets = []
    for name in cases:
        lp = log_path_for(args, out, name, len(cases))
        if lp:
            explicit = bool(args.log)
            for q in (lp, events_path_for(lp), checkpoints_path_for(lp)):
                output_file(q, "--log" if explicit else "--out", overwrite=args.overwrite or not explicit,
                            protect=[args.config])
        targets.append(lp)
    log_sinks: list = []
    bar = None
    prefetch: ImportWhileFlying | None = None
    stopped = None
    drawing = False
    drawn: list = []
    # with figures to draw, the logs' rows are written while the figure child draws (held until then;
    # events and checkpoints are written as they come); without, as they are flown
    held = HeldRows() if not args.no_plots else None

    def write_held() -> None:
        # whole blocks: a stop that comes meanwhile takes effect once the rows held are written
        with deferred() as got:
            if held is not None:
                held.write()
        if got:
            signal.raise_signal(got[0])

    try:
        for c, name, lp in zip(cfgs, cases, targets, strict=False):
            # every record reaches the kernel with one write (a killed run keeps all complete rows);
            # fsync, which only guards against power loss, every 1000 rows keeps the run fast
            if lp:
                w = TelemetryLogWriter(lp, make_meta(c, case=name, kind="sim"), record_columns(3),
                                       fsync_every=1000, overwrite=True)
                log_sinks.append(LogSink(w, 3, EventLogWriter(events_path_for(lp), overwrite=True),
                                         checkpoint_writer=CheckpointWriter(checkpoints_path_for(lp), overwrite=True)))
            else:
                log_sinks.append(None)
        if not args.no_plots:
            from rwdither.backends import population
            prefetch = ImportWhileFlying("rwdither.tools.plots", population._fly)
        t0 = time.monotonic()
        bar = Progress(f"sim {len(cases)} case(s)", base.scenario.duration_s, unit="s simulated")
        # Ctrl-C, SIGTERM, SIGHUP until the last figure: stop, write and close (fsync) the logs, one line
        with stop_signals(sigint=True) as stop:
            try:
                with held_rows(held) if held is not None else nullcontext():
                    results = simulation.run(cfgs, progress=lambda t, total: (bar(t, total), stop.check()),
                                             sinks=[[s] if s else [] for s in log_sinks])
                sim_wall = time.monotonic() - t0
                bar.close()
                res = dict(zip(cases, results, strict=False))
                papers = {name: paper_row(name, c) for name, c in zip(cases, cfgs, strict=True)}
                if not args.no_plots:
                    drawing = True
                    if prefetch is not None:
                        prefetch.join()
                    from rwdither.tools import plots
                    # on both cores (docs/architecture.md, "Speed"): this process writes the logs while the
                    # figure child draws its share, then draws the rest
                    tasks: list = [(2.0, plots.case_figure, (r, name, out / f"{name}.png", papers[name]))
                                   for name, r in res.items()]
                    tasks += [(1.0, plots.comparison_figure, (res, out / "comparison.png")),
                              (1.0, plots.aliasing_figure, (base, out / "dither_aliasing.png"))]
                    # a stop while drawing: the figure child killed and reaped, the logs written, one line
                    with own_children():
                        drawn = plots.render(tasks, first=(LOG_COST_PER_ROW * (held.rows if held else 0),
                                                           write_held))
            except BaseException:
                if stop.signum is None:
                    raise                 # an error (of the run, the figures or a log), not a stop
                stopped = stop
    finally:
        if prefetch is not None:
            prefetch.cancel()
        if bar is not None:
            bar.close()
        with deferred():
            try:
                if held is not None:
                    held.write()          # the rows flown and not yet written (a stop, an error)
            finally:
                for s in log_sinks:
                    if s:
                        s.close()         # the final fsync
    if stopped is not None:
        closed = ", ".join(str(s.writer.path) for s in log_sinks if s) or "none"
        where = " while drawing the figures" if drawing else ""
        print(f"rwdither sim: stopped ({signal_name(stopped.which())}){where}; logs closed: {closed}", file=sys.stderr)
        return stopped.exit_code()
    writers = [s.writer for s in log_sinks if s]
    metrics = {k: {kk: r.metrics[kk] for kk in ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s")}
               for k, r in res.items()}
    from rwdither.harness.simulation import ADAPT_METRICS
    for k, r in res.items():
        if "adaptive_series" in r.metrics:      # the roll wheel's in-flight estimates (docs/adaptive.md)
            metrics[k]["adaptive"] = {kk[len("adapt_"):]: r.metrics[kk] for kk in ADAPT_METRICS}
    rat = ratios(metrics)
    figs = []
    for made in drawn:
        figs += [str(f) for f in (made if isinstance(made, list) else [made])]
    wall = time.monotonic() - cli.STARTED_S       # the whole command: start-up, run, logs, figures
    if args.json:
        print(json.dumps({"cases": metrics, "ratios": rat, "config_hash": base.hash, "wall_s": wall,
                          "simulation_wall_s": sim_wall,
                          "figures": figs, "logs": [str(w.path) for w in writers],
                          "event_logs": [str(s.event_writer.path) for s in log_sinks if s]}, indent=2))
        return 0
    print(f"rwdither sim: {len(cases)} case(s), {base.scenario.duration_s:.0f} s simulated at "
          f"{base.controller.rate_hz:g} Hz in {wall:.1f} s wall, {sim_wall:.1f} s of it simulating "
          f"(config {base.hash})")
    print()
    print(f"{'case':<20}{'peak roll err [arcsec]':>24}{'stuck [s]':>16}{'crossing [s]':>18}")
    print(f"{'':<20}{'ours':>12}{'paper':>12}{'ours':>8}{'paper':>8}{'ours':>9}{'paper':>9}")
    for name, m in metrics.items():
        p = papers[name] or {}             # "-": not the paper's scenario for this case
        f = lambda v, fmt: (fmt.format(v) if v is not None else "-")  # noqa: E731
        print(f"{name:<20}{m['peak_roll_error_arcsec']:>12.2f}{f(p.get('peak_roll_error_arcsec'), '{:.1f}'):>12}"
              f"{m['stuck_s']:>8.1f}{f(p.get('stuck_s'), '{:.0f}'):>8}"
              f"{m['crossing_t_s']:>9.1f}{f(p.get('crossing_t_s'), '{:.0f}'):>9}")
    for name, m in metrics.items():
        a = m.get("adaptive")
        if a:
            print(f"{name}: roll wheel's in-flight estimates at the crossing: beta2 "
                  f"{a['coulomb_nm_at_crossing'] * 1e3:.4f} mN-m ({a['coulomb_err_at_crossing']:+.2%} of the truth), "
                  f"D {a['viscous_nm_s_rad_at_crossing']:.6f} N-m-s/rad ({a['viscous_err_at_crossing']:+.2%})")
    print()
    print(f"{'ratio':<36}{'ours':>10}{'paper':>10}")
    on_paper = {name for name in cases if papers[name]}
    for k, v in rat.items():
        pr = PAPER_RATIOS[k] if set(k.split("_over_")) <= on_paper else None
        print(f"{k:<36}{(f'{v:.1f}' if v is not None else '-'):>10}{(f'{pr:.1f}' if pr else '-'):>10}")
    print()
    if figs:
        print("figures: " + ", ".join(figs))
    logs = [str(w.path) for w in writers]
    if logs:
        print("telemetry logs: " + ", ".join(logs))
    print("Where and why these differ from the paper: docs/physics.md")
    return 0
