"""``rwdither montecarlo``: N dispersed runs of the zero-crossing scenario per case (docs/montecarlo.md).

    rwdither montecarlo [CONFIG] --n N --seed S [--case NAME]... [--dispersions SET] [--vary SPEC]...
                        [--workers W] [--scheduler ADDRESS] [--out DIR] [--json]

Per case: median, p95 and max of the peak roll error and the stuck time; ``DIR/montecarlo.csv`` (one
row per run: case, index, seed, every dispersed value, the metrics; ``pandas.read_csv`` loads it),
``DIR/montecarlo_cdf.png`` (the CDF of the peak error per case) and ``DIR/montecarlo_params.png``
(the peak error against each dispersed parameter). Progress on stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from rwdither.fsw import config as cfgmod
from rwdither.fsw.config import ConfigError
from rwdither.tools.cliutil import out_dir
from rwdither.tools.signals import deferred, own_children, stop_line, stop_signals


def register(sub) -> None:
    p = sub.add_parser("montecarlo", help="Monte Carlo of the zero-crossing over wheel and sensor uncertainty",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_population_args(p)
    p.add_argument("--case", action="append", help="case to run (repeatable; default: every case of the config)")
    p.add_argument("--out", default="rwdither-out", help="output directory (table and figures)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.set_defaults(func=main)


def add_population_args(p, n_default: int = 100) -> None:
    p.add_argument("config", nargs="?", help="config YAML (default: the embedded paper scenario); may carry a "
                                             "montecarlo: {dispersions: ...} section")
    p.add_argument("--n", type=int, default=n_default, help=f"runs per case (default {n_default})")
    p.add_argument("--seed", type=int, default=1, help="population seed (default 1)")
    p.add_argument("--dispersions", default=None, metavar="SET",
                   help="embedded dispersion set (wheel, identified, full; default: the config's section, else wheel)")
    p.add_argument("--vary", action="append", default=[], metavar="PATH=KIND:VALUES",
                   help="add or replace one dispersion, e.g. wheel.beta2_nm=scale:1.0,1.5 or "
                        "controller.rate_hz=choice:2,5; PATH=none removes one (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value before the dispersions (repeatable)")
    p.add_argument("--workers", type=int, default=None,
                   help="local Dask worker processes (default: this machine's cores; 0 = in this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask cluster (e.g. tcp://host:8786) instead of a local one")
    p.add_argument("--batch", type=int, default=None, help="vehicles per task (default: 8-32, from N and workers)")


class Progress:
    """Runs done, rate and ETA on stderr (one updating line on a terminal, a few lines otherwise)."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.last_q = -1

    def __call__(self, done: int, total: int) -> None:
        el = time.monotonic() - self.t0
        rate = done / el if el > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else float("nan")
        msg = f"{self.label}: {done}/{total} runs, {rate:.2f} runs/s, ETA {eta:.0f} s"
        if self.tty:
            sys.stderr.write("\r" + msg + ("\n" if done >= total else ""))
            sys.stderr.flush()
        else:
            q = 10 * done // max(1, total)
            if q != self.last_q or done >= total:
                self.last_q = q
                print(msg, file=sys.stderr)


MAX_RUNS_PER_CASE = 1_000_000


def max_workers() -> int:
    """Most local worker processes ``--workers`` may ask for: four per core (at least 4)."""
    return 4 * max(1, os.cpu_count() or 1)


def check_population_args(args) -> None:
    """``--n``, ``--seed``, ``--workers``, ``--batch`` and ``--scheduler`` (parsed, not connected):
    one ConfigError line each."""
    from rwdither.harness import montecarlo as mc
    if not 1 <= args.n <= MAX_RUNS_PER_CASE:
        raise ConfigError(f"--n {args.n}: must be 1..{MAX_RUNS_PER_CASE} runs per case")
    if not 0 <= args.seed < 2 ** 63:
        raise ConfigError(f"--seed {args.seed}: must be 0..2^63-1")
    if args.workers is not None and not 0 <= args.workers <= max_workers():
        raise ConfigError(f"--workers {args.workers}: must be 0..{max_workers()} (four per core)")
    if args.batch is not None and not 1 <= args.batch <= 100_000:
        raise ConfigError(f"--batch {args.batch}: must be 1..100000 vehicles per task")
    if args.scheduler is not None:
        mc.parse_scheduler(args.scheduler)


def prepare(args):
    """Everything ``rwdither montecarlo`` checks before it starts a cluster: the arguments, the config
    (and its cases and ``--set``), the dispersions (``--vary``) and every run's drawn config, validated
    here. -> (cases' raw mappings, dispersions, run specs); ConfigError otherwise."""
    from rwdither.harness import montecarlo as mc
    check_population_args(args)
    cfg, file_disp = mc.load_config(args.config)
    if args.config is None:
        from rwdither.tools.design import with_robust_case
        cfg = with_robust_case(cfg)         # as rwdither sim: the designed case beside the paper's
    if args.set:
        cfg = cfg.with_overrides(cfgmod.parse_set(args.set))
    disp = mc.resolve_dispersions(file_disp, args.dispersions, args.vary)
    cases = args.case or list(cfg.cases) or [None]
    raws = {(c or "nominal"): mc.case_raw(cfg, c) for c in cases}
    specs = mc.population(raws, disp, args.n, args.seed)
    mc.check_population(specs)
    return raws, disp, specs


def client_for(args):
    """(context manager yielding a Dask client or None, worker count asked)."""
    from contextlib import nullcontext

    from rwdither.harness import montecarlo as mc
    if args.scheduler is not None:
        return mc.LocalDask(scheduler=mc.parse_scheduler(args.scheduler)[0]), None
    w = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if not 0 <= w <= max_workers():
        raise ConfigError(f"--workers {w}: must be 0..{max_workers()} (four per core)")
    if w == 0:
        return nullcontext(None), 0
    return mc.LocalDask(workers=w), w


def main(args) -> int:
    from rwdither.harness import montecarlo as mc
    raws, disp, specs = prepare(args)
    out = out_dir(args.out)             # before any run: a bad --out costs nothing
    ctx, _ = client_for(args)
    workers = 0
    t0 = t_up = time.monotonic()
    with own_children(), stop_signals() as stop:    # the cluster's processes end with the command
        try:
            with ctx as client:       # the cluster's start-up and the workers' warm-up, timed apart
                workers = mc.n_workers_of(client)
                mc.warm_up(client)
                t0 = time.monotonic()
                shown = Progress(f"montecarlo {len(raws)} case(s) x {args.n}")

                def progress(done: int, total: int) -> None:
                    shown(done, total)
                    stop.check()            # a stop whose own raise was lost ends the runs here
                rows = mc.execute(specs, client=client, batch=args.batch, progress=progress)
        except KeyboardInterrupt as e:
            rows = getattr(e, "rows", [])
            with deferred():
                return _stopped(args, stop, rows, list(raws), disp, out, workers, time.monotonic() - t0)
        wall = time.monotonic() - t0
    startup = t0 - t_up
    sim_s = sum(float(s.values.get("scenario.duration_s", s.raw["scenario"]["duration_s"])) for s in specs)
    summary = mc.summarize(rows, list(raws))
    table = mc.write_table(rows, out / "montecarlo.csv")
    figs = []
    if not args.no_plots:
        from rwdither.tools import mc_plots
        figs.append(str(mc_plots.cdf_figure(rows, list(raws), out / "montecarlo_cdf.png")))
        if disp:
            figs.append(str(mc_plots.param_figure(rows, list(raws), sorted(disp), out / "montecarlo_params.png")))
    res = {"n": args.n, "workers": workers, "sim_s_per_wall_s": sim_s / wall if wall > 0 else None,
           "wall_s": wall, "startup_s": startup, "total_wall_s": startup + wall, "seed": args.seed,
           "dispersions": {p: d.spec() for p, d in sorted(disp.items())},
           "cases": summary, "table": str(table), "figures": figs}
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"rwdither montecarlo: {len(raws)} case(s) x {args.n} runs, seed {args.seed}, "
          f"{workers or 'no'} worker(s), {wall:.1f} s wall for the runs ({res['sim_s_per_wall_s']:.0f} sim s / "
          f"wall s) after {startup:.1f} s of cluster start-up and warm-up, {startup + wall:.1f} s in all")
    print("dispersions: " + (", ".join(f"{p} {d.spec()}" for p, d in sorted(disp.items())) or "none"))
    print()
    print(f"{'case':<20}{'peak roll error [arcsec]':>30}{'stuck [s]':>27}")
    print(f"{'':<20}{'median':>10}{'p95':>10}{'max':>10}{'median':>9}{'p95':>9}{'max':>9}")
    for c, s in summary.items():
        pk, st = s["peak_roll_error_arcsec"], s["stuck_s"]
        print(f"{c:<20}{pk['median']:>10.2f}{pk['p95']:>10.2f}{pk['max']:>10.2f}"
              f"{st['median']:>9.1f}{st['p95']:>9.1f}{st['max']:>9.1f}")
    print()
    print(f"table: {table}")
    if figs:
        print("figures: " + ", ".join(figs))
    return 0


def _summary_table(summary: dict) -> None:
    print(f"{'case':<20}{'peak roll error [arcsec]':>30}{'stuck [s]':>27}")
    print(f"{'':<20}{'median':>10}{'p95':>10}{'max':>10}{'median':>9}{'p95':>9}{'max':>9}")
    f = lambda v, fmt: fmt.format(v) if v is not None else "-"  # noqa: E731
    for c, s in summary.items():
        pk, st = s["peak_roll_error_arcsec"], s["stuck_s"]
        print(f"{c:<20}{f(pk['median'], '{:.2f}'):>10}{f(pk['p95'], '{:.2f}'):>10}{f(pk['max'], '{:.2f}'):>10}"
              f"{f(st['median'], '{:.1f}'):>9}{f(st['p95'], '{:.1f}'):>9}{f(st['max'], '{:.1f}'):>9}")


def _stopped(args, stop, rows: list, cases: list, disp: dict, out: Path, workers: int, wall: float) -> int:
    """A stop signal (or Ctrl-C) mid-population: the runs finished so far go to the table and their
    summary to stdout (no figures), then the one stop line on stderr; exit 128 + the signal."""
    from rwdither.harness import montecarlo as mc
    total = len(cases) * args.n
    summary = mc.summarize(rows, cases)
    table = str(mc.write_table(rows, out / "montecarlo.csv")) if rows else None
    if args.json:
        print(json.dumps({"n": args.n, "workers": workers, "wall_s": wall, "seed": args.seed,
                          "dispersions": {p: d.spec() for p, d in sorted(disp.items())}, "cases": summary,
                          "table": table, "figures": [], "stopped": stop.which().name,
                          "runs_done": len(rows), "runs_total": total}, indent=2))
    elif rows:
        print(f"rwdither montecarlo: stopped after {len(rows)} of {total} runs ({len(cases)} case(s) x {args.n}), "
              f"seed {args.seed}: statistics of the finished runs only")
        print()
        _summary_table(summary)
        print()
        print(f"table: {table}")
    sys.stdout.flush()
    what = (f"{len(rows)} of {total} runs finished, written to {table}" if rows
            else f"no run of {total} finished, nothing written")
    print(stop_line("montecarlo", stop, what), file=sys.stderr)
    return stop.exit_code()
