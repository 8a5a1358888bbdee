"""``rwdither design``: the offset + dither design that minimises the p95 (or max) of the peak roll error
over a Monte Carlo population of wheels (docs/montecarlo.md).

    rwdither design [CONFIG | --from-log LOG [--fit LIST]] [--objective p95|max] [--n N] [--trials T]
                    [--dispersions SET] [--vary SPEC]... [--workers W] [--scheduler ADDRESS]
                    [--write-config OUT.yaml] [--json]

``--from-log LOG`` identifies the wheel first (``rwdither identify``, e.g. on a logged coast-down) and
centres the dispersions on the identified wheel; ``--fit LIST`` is identify's (``beta2,D`` for a
zero-crossing log, whose motor drives the wheel through zero). ``--write-config OUT.yaml`` writes the flight config
that flies the design (its compensation section is the design, case ``robust`` names it, case
``offset_dither`` is the same design) and ``OUT.bench.yaml``, the bench config naming it: ``rwdither
sim OUT.yaml`` compares the design with ``uncompensated``; ``rwdither bench --emulated can
OUT.bench.yaml --experiment zero-crossing`` (whose default case is offset_dither) flies it.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import yaml
from rwdither.fsw import config as cfgmod
from rwdither.fsw.config import ConfigError
from rwdither.fsw.errors import RwditherError
from rwdither.tools.cliutil import UsageError, input_file, output_file
from rwdither.tools.montecarlo import add_population_args, client_for
from rwdither.tools.signals import deferred, own_children, stop_line, stop_signals

ROBUST_CONFIG = "robust.yaml"


def register(sub) -> None:
    p = sub.add_parser("design", help="design the compensation for a wheel population (Monte Carlo optimiser)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_population_args(p, n_default=64)
    p.add_argument("--from-log", default=None, metavar="LOG",
                   help="identify the wheel from this log first (rwdither identify) and design for it")
    p.add_argument("--wheel", type=int, default=None, metavar="N", help="with --from-log: the log's wheel N")
    p.add_argument("--fit", default=None, metavar="LIST",
                   help="with --from-log: the parameters to identify, comma separated (rwdither identify --fit; "
                        "default beta1,beta2,D,alpha; beta2,D for a log whose motor drives the wheel through zero)")
    p.add_argument("--objective", choices=("p95", "max"), default="p95",
                   help="statistic of the peak roll error to minimise (default p95)")
    p.add_argument("--trials", type=int, default=48, help="designs to evaluate (default 48)")
    p.add_argument("--generation", type=int, default=4, help="designs evaluated together (default 4)")
    p.add_argument("--no-start", action="store_true",
                   help="do not evaluate the config's own and the known designs first (a search from scratch)")
    p.add_argument("--write-config", default=None, metavar="OUT.yaml", help="write the config that flies the design")
    p.add_argument("--top", type=int, default=5, help="runner-up designs to report (default 5)")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.set_defaults(func=main)


class IdentifyFailed(RwditherError):
    pass


def identified_config(log: str, wheel: int | None = None, config: str | None = None,
                      fit: str | None = None) -> tuple[cfgmod.Config, dict]:
    """``rwdither identify LOG --write-config [--fit LIST]`` -> (the config with the identified wheel,
    identify's JSON)."""
    from rwdither.tools import cli
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "identified.yaml"
        argv = ["identify", str(log), "--write-config", str(out), "--json"]
        if wheel is not None:
            argv += ["--wheel", str(wheel)]
        if config is not None:
            argv += ["--config", config]
        if fit is not None:
            argv += ["--fit", fit]
        buf, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
            rc = cli.main(argv)
        if rc != 0 or not out.exists():
            raise IdentifyFailed(f"--from-log {log}: identify failed: {err.getvalue().strip() or rc}")
        cfg = cfgmod.load(out)
    info = json.loads(buf.getvalue())
    return cfg, info


def robust_compensation() -> dict:
    """The compensation section of the embedded designed config (configs/robust.yaml)."""
    text = resources.files("rwdither.configs").joinpath(ROBUST_CONFIG).read_text()
    return cfgmod.load_yaml_text(text, f"configs/{ROBUST_CONFIG}")["compensation"]


def with_robust_case(cfg: cfgmod.Config) -> cfgmod.Config:
    """``cfg`` with case ``robust`` (the embedded designed compensation) added, if it has none."""
    if "robust" in cfg.cases:
        return cfg
    raw = copy.deepcopy(cfg.raw)
    raw.setdefault("cases", {})
    raw["cases"] = {**raw["cases"], "robust": {"compensation": robust_compensation()}}
    return cfgmod.from_mapping(raw)


def write_config(cfg: cfgmod.Config, design: dict, path: str | Path, header: str) -> Path:
    from rwdither.harness import design as dz
    raw = copy.deepcopy(cfg.raw)
    raw["compensation"] = dz.compensation_for(cfg, design)
    unc = (cfg.cases or {}).get("uncompensated", {"compensation": {"coulomb_ff": False, "offset": False,
                                                                   "dither": False}})
    raw["cases"] = {"uncompensated": unc, "robust": {}, "offset_dither": {}}
    cfgmod.from_mapping(raw)          # never write a table that would not load
    text = (header + "# cases: robust = the design; offset_dither = the same design (the bench's default\n"
            "# zero-crossing case); uncompensated for comparison.\n"
            + yaml.safe_dump(raw, sort_keys=False, default_flow_style=False))
    p = Path(path)
    p.write_text(text)
    return p


def bench_path_for(path: str | Path) -> Path:
    """``mywheel.yaml`` -> ``mywheel.bench.yaml``: the bench config that flies it."""
    p = Path(path)
    return p.with_name(p.stem + ".bench.yaml")


def write_bench_config(flight_path: str | Path) -> Path:
    """A bench config (harness.bench.load_bench: sections bench, can, ...) naming the flight config."""
    b = bench_path_for(flight_path)
    b.write_text("# bench config that flies the designed flight config (rwdither design)\n"
                 + yaml.safe_dump({"bench": {"flight_config": str(Path(flight_path).resolve())}}, sort_keys=False))
    return b


def main(args) -> int:
    from rwdither.harness import design as dz
    from rwdither.harness import montecarlo as mc
    from rwdither.tools.montecarlo import check_population_args
    check_population_args(args)       # --n, --seed, --workers, --batch, --scheduler, as montecarlo checks them
    if not 1 <= args.trials <= 100_000 or not 1 <= args.generation <= 1000:
        raise ConfigError("--trials must be 1..100000 and --generation 1..1000")
    if args.fit is not None and not args.from_log:
        raise UsageError("--fit: the parameters identify fits from --from-log LOG; give --from-log")
    input_file(args.from_log, "--from-log")
    # every output checked before the search (minutes): a bad path costs nothing
    if args.write_config:
        for p in (args.write_config, bench_path_for(args.write_config)):
            output_file(p, "--write-config", overwrite=True, protect=[args.config, args.from_log])
    ident = None
    if args.from_log:
        cfg, ident = identified_config(args.from_log, args.wheel, args.config, args.fit)
        file_disp = None
        source = f"wheel identified from {args.from_log}"
    else:
        cfg, file_disp = mc.load_config(args.config)
        source = args.config or "the embedded paper wheel"
    if args.set:
        cfg = cfg.with_overrides(cfgmod.parse_set(args.set))
    disp = mc.resolve_dispersions(file_disp, args.dispersions, args.vary)
    ctx, _ = client_for(args)
    t0 = time.monotonic()
    workers = 0
    with own_children(), stop_signals() as stop:    # the cluster's processes end with the command
        try:
            with ctx as client:
                mc.warm_up(client)
                workers = mc.n_workers_of(client)
                res = dz.design(cfg, disp, n=args.n, trials=args.trials, generation=args.generation,
                                objective=args.objective, seed=args.seed, client=client, start=not args.no_start,
                                seeds=[] if args.no_start else dz.KNOWN,
                                progress=lambda s: (print(s, file=sys.stderr), stop.check()))
        except KeyboardInterrupt as e:
            with deferred():            # the best so far, reported and written whole
                return _report(args, cfg, disp, source, ident, getattr(e, "partial", None), workers,
                               time.monotonic() - t0, stop)
    return _report(args, cfg, disp, source, ident, res, workers, time.monotonic() - t0)


def _report(args, cfg, disp, source: str, ident, res, workers: int, wall: float, stop=None) -> int:
    """The results on stdout first, then the config files (a failing write still leaves the results),
    then, for a stopped search (``stop``), the one stop line; -> the exit code."""
    from rwdither.harness import design as dz
    if res is None:                     # stopped before the first generation was through
        print(stop_line("design", stop, f"no design evaluated of {args.trials}; nothing written"), file=sys.stderr)
        return stop.exit_code()
    best = res.best
    path = str(args.write_config) if args.write_config else None
    bench_path = str(bench_path_for(path)) if path else None
    top = res.ranked[:max(1, args.top)]
    done = f"stopped after {len(res.ranked)} of {args.trials} designs: the best so far; " if stop else ""
    if args.json:
        out = {"best": dz.flat(best.design, cfg), "objective": args.objective,
               "peak_roll_error_arcsec": best.peak, "stuck_s": best.stuck, "config_path": path,
               "bench_config_path": bench_path,
               "n": args.n, "trials": len(res.ranked), "workers": workers, "wall_s": wall, "seed": args.seed,
               "runners_up": [{"design": dz.flat(e.design, cfg), "peak_roll_error_arcsec": e.peak,
                               "stuck_s": e.stuck} for e in top[1:]],
               "start": ({"design": dz.flat(res.start.design, cfg), "peak_roll_error_arcsec": res.start.peak,
                          "stuck_s": res.start.stuck} if res.start else None),
               "dispersions": {p: d.spec() for p, d in sorted(disp.items())}}
        if ident is not None:
            out["identified"] = {k: ident[k] for k in ("beta1", "beta2", "D", "alpha")}
        if stop is not None:
            out.update({"stopped": stop.which().name, "trials_asked": args.trials})
        print(json.dumps(out, indent=2))
    else:
        if ident is not None:
            print("identified wheel: " + ", ".join(f"{k} {ident[k]:.5g}" for k in ("beta1", "beta2", "D", "alpha")))
        print(f"rwdither design: {done}{len(res.ranked)} designs x {args.n} runs, objective {args.objective}, "
              f"{workers or 'no'} worker(s), {wall:.0f} s wall")
        print()
        print(f"{'#':<4}{'offset/b2':>10}{'window/LSB':>11}{'estim.':>7}{'sign rule':>14}{'dither':>26}"
              f"{'median':>9}{'p95':>8}{'max':>8}{'stuck p95':>10}")
        rows = top + ([res.start] if res.start and res.start not in top else [])
        for k, e in enumerate(rows):
            d = e.design
            dith = (f"{d['dither_amplitude_x_beta2']:.2f} b2 {d['dither_freq_rad_s']:.1f} r/s "
                    f"{d['dither_placement'][:4]}" if d["dither"] else "off")
            tag = ("best" if k == 0 else str(k + 1)) + ("*" if e is res.start else "")
            est = "on" if d["rate_estimator"] else "off"
            print(f"{tag:<6}{d['offset_x_beta2']:>8.3f}{d['window_lsb']:>11.2f}{est:>7}"
                  f"{d['sign_rule']:>14}{dith:>26}{e.peak['median']:>9.2f}{e.peak['p95']:>8.2f}"
                  f"{e.peak['max']:>8.2f}{e.stuck['p95']:>10.1f}")
        if res.start:
            print("* the config's own design")
        print()
    sys.stdout.flush()
    if path:
        hdr = (f"# compensation designed by rwdither design for {source}: objective {args.objective} of the peak\n"
               f"# roll error over {args.n} dispersed runs (seed {args.seed}; "
               + ", ".join(f"{p} {d.spec()}" for p, d in sorted(disp.items())) + ")\n"
               + (f"# stopped ({stop.which().name}) after {len(res.ranked)} of {args.trials} designs: "
                  f"the best of those\n" if stop else "")
               + f"# reproduce: rwdither {' '.join(sys.argv[1:]) if sys.argv[1:2] == ['design'] else 'design'}\n"
               f"# {args.objective} {best.value:.3f} arcsec, median {best.peak['median']:.3f}, "
               f"max {best.peak['max']:.3f}\n")
        write_config(cfg, best.design, path, hdr)
        write_bench_config(path)
        if not args.json:
            print(f"config: {path}; bench config: {bench_path}")
            print(f"fly it: rwdither sim {path}; rwdither bench --emulated can {bench_path} --experiment zero-crossing")
    if stop is not None:
        what = (f"best of {len(res.ranked)} of {args.trials} designs "
                + (f"written to {path}" if path else "printed"))
        print(stop_line("design", stop, what), file=sys.stderr)
        return stop.exit_code()
    return 0
