"""``rwdither replay LOG``: logged inputs through a fresh flight code, deterministically (REQ RPL-001..007).

What LOG is decides what happens (the first line is sniffed, then the suffix):

- a telemetry log (``# rwdither-log v1``, as ``rwdither sim`` writes): its config is rebuilt from the
  meta (``fsw.config.from_mapping(meta["config"])``; a sim log's meta holds the case config already
  merged), a fresh ``FlightSoftware`` is fed the logged inputs through ``backends.replay.ReplayBackend``
  and the recomputed records are kept; ``--diff`` compares them with the logged ones over
  ``fsw.app.output_columns(n)``, bit for bit; ``--config``/``--set`` with a config that differs from
  the log's is a what-if replay (diff, table + plot); ``--update-reference`` rewrites LOG with the
  recomputed records;
- a raw CAN log (``.blf``, ``.asc``, candump ``.log``, ``.trc``, ``.mf4``): its frames are sent, in
  order and stamped with their logged times, onto a python-can ``virtual`` bus (``--channel``)
  where a ``ListenOnlyCanWheel`` decodes them; its tach samples go to a one-wheel flight
  code at the control rate on the logged timeline; a summary of the frames and of the commands;
- any other file: a plain tach CSV (``fsw.telemetry.log.TACH_CSV_DOC``): one wheel's compensation
  without attitude control, ``request_nm`` from an optional column, commands written to a log in --out.

The replay itself is ``harness.replay`` (the loops), ``ground.replay`` and ``ground.diff`` (its
pieces and its diff); a raw CAN log's and a tach CSV's command is ``tools.replay_raw``.

Exit status: 0 done (a what-if replay included); 1 ``--diff`` found differences with the log's own
config (a regression: a result, returned by the command); 2 bad input (unreadable, truncated,
corrupt, reordered or mismatched log, NaN, a meta config that does not hash to the meta's
``config_hash``, each without ``--force`` where it applies), with one message on stderr naming the
file and the line or record.
"""
from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
from rwdither.fsw import config as cfgmod
from rwdither.fsw.errors import ExitCode
from rwdither.fsw.telemetry.channels import wheel_column as W
from rwdither.ground.diff import diff_columns, diff_events, whatif_table
from rwdither.ground.replay import (
    CheckpointSink,
    OutputRun,
    ReplayInputError,
    ReplayRun,
    log_kind,
    usable_cores,
    write_events,
    write_records,
)
from rwdither.harness.replay import replay_log, replay_outputs

REPLAY_SUFFIX = ".replay.log.csv"


def register(sub) -> None:
    p = sub.add_parser("replay", help="replay a telemetry, CAN or tach log through the flight code",
                       description="Feed the inputs recorded in LOG to a fresh flight software instance, "
                                   "cycle by cycle on a simulated clock, and compare what it computes with "
                                   "what was logged (bit for bit). Also: what-if replays with another config, "
                                   "raw CAN logs onto a virtual bus, plain tach CSV files through one wheel's "
                                   "compensation.")
    p.add_argument("log", metavar="LOG", help="telemetry log (.log.csv), raw CAN log (.blf/.asc/.log) or tach CSV")
    p.add_argument("--diff", action="store_true", help="compare recomputed outputs with the logged ones")
    p.add_argument("--config", metavar="OTHER.yaml",
                   help="replay with this config instead of the log's (a what-if replay if it differs)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable)")
    p.add_argument("--force", action="store_true",
                   help="replay although the log is truncated or its meta config does not hash to its "
                        "config_hash (edited or corrupt meta)")
    p.add_argument("--realtime", action="store_true", help="pace the cycles at the logged times")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="telemetry log with checkpoints: replay it in up to N pieces at once, one process "
                        "each (default: the usable cores; 1: one piece)")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.add_argument("--out", help="output directory (replayed log, what-if plot; default rwdither-out for "
                                 "what-if and tach CSV runs, nothing written otherwise)")
    p.add_argument("--update-reference", action="store_true",
                   help="rewrite LOG with the recomputed records (after an intended change of the flight code)")
    p.add_argument("--channel", default=None,
                   help="virtual CAN channel for a raw CAN log (default: a new unique one)")
    p.add_argument("--other-node", type=int, action="append", default=[], metavar="N",
                   help="raw CAN log: CANopen node N (1-127) is another device on the bus, e.g. a CiA 404 "
                        "torque sensor; its frames are counted, not taken as the drive's unexpected frames")
    p.set_defaults(func=main)


def whatif_plot(log_data, records: list, wheels: list[int], path: Path, title: str) -> Path:
    """PNG of the logged and replayed command streams of ``wheels`` (one panel each)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = log_data.data["t_s"].astype(np.float64)
    fig, axes = plt.subplots(len(wheels), 1, figsize=(10, 3.2 * len(wheels)), sharex=True, squeeze=False)
    for ax, i in zip(axes[:, 0], wheels, strict=False):
        ax.step(t, log_data.data[W("cmd_torque_nm", i)].astype(np.float64), where="post", label="logged", lw=1.2)
        ax.step(t, [r[W("cmd_torque_nm", i)] for r in records], where="post", label="replayed", lw=1.0, ls="--")
        inw = log_data.data[W("in_window", i)].astype(bool)
        if inw.any():
            ax.fill_between(t, 0, 1, where=inw, step="post", color="0.85", transform=ax.get_xaxis_transform(),
                            label="tach in window (logged)")
        ax.set_ylabel(f"wheel {i} cmd [N-m]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("mission time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(args) -> int:
    """The command. Its results' exit statuses are its own (1: ``--diff`` found differences, 2: a
    CAN log whose frames did not all reach the driver); an error it raises (a bad log, a bad
    config) is mapped to its exit status by ``tools.cli.main``, as for every command."""
    from rwdither.tools.signals import own_children, stop_line, stop_signals

    # Ctrl-C, SIGTERM, SIGHUP: the pieces' processes killed and reaped, one line, exit 128 + the signal
    with own_children(), stop_signals() as stop:
        try:
            kind = log_kind(args.log)
            if kind == "telemetry":
                from rwdither.fsw.loop import paused_gc
                with paused_gc():          # a day's log is millions of small objects: no collection passes
                    return _main_telemetry(args)
            from rwdither.tools import replay_raw
            if kind == "can":
                return replay_raw.main_can(args)
            return replay_raw.main_tach_csv(args)
        except KeyboardInterrupt:
            sys.stdout.flush()
            print(stop_line("replay", stop, f"the replay of {args.log} did not finish: no comparison made, "
                                            f"no result"), file=sys.stderr)
            return stop.exit_code()


def _other_config(args, meta: dict):
    """The config to replay with: --config (with the log's case applied if it has it) and --set."""
    if args.config:
        cfg = cfgmod.load(args.config)
        case = meta.get("case")
        if case and case in cfg.cases:
            cfg = cfg.with_case(case)
    else:
        cfg = None
    return cfg


def _main_telemetry(args) -> int:
    from rwdither.backends.replay import wheel_count
    from rwdither.fsw.app import output_columns, record_columns
    from rwdither.fsw.telemetry.checkpoints import (
        CHECKPOINT_EVERY_CYCLES,
        CheckpointError,
        checkpoints_path_for,
        read_checkpoints,
    )
    from rwdither.fsw.telemetry.events_log import event_rows, events_path_for, read_events
    from rwdither.fsw.telemetry.log import make_meta
    from rwdither.ground.logs import fill_later_columns, read_log
    from rwdither.tools.cliutil import held_log_records
    with held_log_records():            # a torn last line is reported once, below, not also by the reader
        log_data = read_log(args.log)
    path = log_data.path
    if log_data.truncated:
        msg = "; ".join(log_data.warnings)
        if not args.force:
            raise ReplayInputError(f"truncated log: {msg} (pass --force to replay the "
                                   f"{log_data.n_records} complete records)")
        print(f"rwdither replay: warning: {msg}", file=sys.stderr)
    meta = log_data.meta
    if "config" not in meta:
        raise ReplayInputError(f"{path}:2: the meta line holds no 'config' (not a flight-software log?)")
    try:
        log_cfg = cfgmod.from_mapping(meta["config"])
    except cfgmod.ConfigError as e:
        raise ReplayInputError(f"{path}:2: the logged config does not validate: {e}") from None
    logged_hash = meta.get("config_hash")
    if logged_hash != log_cfg.hash and not args.force:
        raise ReplayInputError(f"{path}:2: the logged config hashes to {log_cfg.hash} but the meta says "
                               f"config_hash {logged_hash!r} (edited or corrupt meta; --force replays anyway)")
    n = wheel_count(log_data)
    if n < 1:
        raise ReplayInputError(f"{path}:3: no tach_t_s_0 column: not a flight-software telemetry log")
    filled = fill_later_columns(log_data, log_cfg, n)
    if filled:
        print(f"rwdither replay: note: {path} was written before the adaptive estimator's channels: its "
              f"{len(filled)} adapt_* columns are taken as the flight code records them with the estimator "
              f"off (from its config)", file=sys.stderr)
    missing = [c for c in record_columns(n) if c not in log_data.data]
    if missing:
        raise ReplayInputError(f"{path}:3: column(s) missing for a {n}-wheel record: {', '.join(missing)}")
    cfg = _other_config(args, meta) or log_cfg
    if args.set:
        cfg = cfg.with_overrides(cfgmod.parse_set(args.set))
    # An explicit --config / --set that changes the config asks for a what-if replay. It is
    # compared with the config rebuilt from the meta (not with the meta's hash, which --force may
    # have let through as corrupt): without --config / --set a replay is always a regression check.
    what_if = bool(args.config or args.set) and cfg.hash != log_cfg.hash
    warnings = list(log_data.warnings)
    needs_records = what_if or args.out or args.update_reference or args.realtime
    cp_path = checkpoints_path_for(path)
    run: ReplayRun | OutputRun
    cp_sink: CheckpointSink | None = None
    if args.jobs is not None and args.jobs < 1:
        raise ReplayInputError(f"--jobs: must be >= 1, got {args.jobs}")
    if needs_records:
        # a log written from this replay (--out, --update-reference) gets its checkpoints at the
        # normal interval, whatever the input's checkpoints are (one at record 1 is no interval)
        cp_sink = CheckpointSink(CHECKPOINT_EVERY_CYCLES)
        run = replay_log(log_data, cfg, n_wheels=n, realtime=args.realtime, sinks=(cp_sink,))
    else:
        cps: dict = {}
        jobs = args.jobs if args.jobs is not None else usable_cores()
        if jobs > 1 and cp_path.exists():
            try:
                ck = read_checkpoints(cp_path)
                cps = ck.states
                cp_warnings = ck.warnings
            except CheckpointError as e:
                cp_warnings = [f"{e} (replayed in one piece)"]
            warnings += cp_warnings
            if not args.json:            # --json carries them in "warnings"
                for w in cp_warnings[:3]:
                    print(f"rwdither replay: warning: {w}", file=sys.stderr)
                if len(cp_warnings) > 3:
                    print(f"rwdither replay: warning: {len(cp_warnings) - 3} more checkpoint lines skipped",
                          file=sys.stderr)
        run = replay_outputs(log_data, cfg, n_wheels=n, checkpoints=cps, jobs=jobs)
    res: dict = {"log": path, "kind": "telemetry", "case": meta.get("case"), "cycles": run.n_cycles, "wheels": n,
                 "config_hash_log": logged_hash, "config_hash_replay": cfg.hash, "what_if": what_if,
                 "wall_s": run.wall_s, "cycles_per_s": run.n_cycles / run.wall_s if run.wall_s > 0 else None,
                 "differences": None, "counters": dict(run.counters), "warnings": warnings,
                 "pieces": [pc.as_dict() for pc in run.pieces]}
    d = None
    if args.diff or what_if:
        d = diff_columns(log_data, run.columns(output_columns(n)), output_columns(n))
        res.update({"differences": d.differences, "cycles_with_differences": d.cycles_with_differences,
                    "first_difference_cycle": d.first[0]["cycle"] if d.first else None,
                    "per_field": d.per_field, "first": d.first})
    ev_path = events_path_for(path)
    ev_diff = None
    if (args.diff or what_if) and ev_path.exists():
        ev_diff = diff_events(read_events(ev_path), event_rows(run.cycle_events))
        res.update({"events_log": str(ev_path), "event_differences": ev_diff["differences"],
                    "events_logged": ev_diff["logged"], "events_replayed": ev_diff["replayed"],
                    "first_event_difference": ev_diff["first"]})
    out = Path(args.out) if args.out else None
    if what_if:
        table = whatif_table(log_data, run.columns(output_columns(n)), n)
        res["whatif"] = table
        wheels = [r["wheel"] for r in table if r["cycles_differing"]]
        if wheels:
            out = out or Path("rwdither-out")
            png = whatif_plot(log_data, run.records, wheels, out / f"{Path(path).name.split('.')[0]}.whatif.png",
                              f"what-if replay of {Path(path).name}: config {logged_hash} -> {cfg.hash}")
            res["plot"] = str(png)
    if out is not None:
        rp = out / (Path(path).name.split(".")[0] + REPLAY_SUFFIX)
        m = make_meta(cfg, kind="replay", source=path, case=meta.get("case"),
                      attitude=meta.get("attitude", True))
        if "initial_state" in meta:
            m["initial_state"] = meta["initial_state"]     # replayed from there: so is this log
        res["replayed_log"] = str(write_records(rp, m, record_columns(n), run.records))
        write_events(events_path_for(rp), run.cycle_events)
        assert cp_sink is not None
        cp_sink.write(checkpoints_path_for(rp))
    if args.update_reference:
        cols = log_data.columns
        extra = {c: log_data.data[c].tolist() for c in cols if c not in run.records[0]}
        m = copy.deepcopy(meta)
        m.pop("text_columns", None)
        m.update(make_meta(cfg))
        m["reference_updated_from"] = logged_hash
        write_records(Path(path), m, cols, run.records, text_columns=meta.get("text_columns", []), extra=extra)
        assert cp_sink is not None
        cp_sink.write(cp_path)
        # the events beside it too, when the changed flight code changed them (else left as logged:
        # the logged ones name a drive fault, which a replay cannot)
        logged_events = read_events(ev_path) if ev_path.exists() else None
        if logged_events is None or diff_events(logged_events, event_rows(run.cycle_events))["differences"]:
            write_events(ev_path, run.cycle_events)
        res["reference_updated"] = path
    if args.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        _print_telemetry(res, d)
    found = (d is not None and d.differences) or (ev_diff is not None and ev_diff["differences"])
    if found and not what_if and not args.update_reference:
        return ExitCode.DIFF_FOUND
    return 0


def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _print_telemetry(res: dict, d) -> None:
    rate = f"{res['cycles_per_s']:.0f} cycles/s" if res["cycles_per_s"] else "-"
    print(f"rwdither replay: {res['cycles']} cycles, {res['wheels']} wheel(s) of {res['log']} "
          f"in {res['wall_s']:.2f} s ({rate}); config {res['config_hash_replay']}"
          + (f" (what-if; log: {res['config_hash_log']})" if res["what_if"] else ""))
    pieces = res.get("pieces") or []
    if len(pieces) > 1:
        kids = sum(1 for pc in pieces if pc["where"] == "child")
        print(f"in {len(pieces)} pieces from the log's checkpoints, {kids} of them in another process")
    for pc in pieces:
        if pc["rerun"]:
            print(f"records {pc['first']}..{pc['end'] - 1} replayed again from the verified state: {pc['why']}")
    if d is not None:
        if d.differences == 0:
            print(f"diff: 0 differences over {len(d.fields)} fields x {d.cycles} cycles (bit for bit)")
        else:
            print(f"diff: {d.differences} differences in {d.cycles_with_differences} of {d.cycles} cycles "
                  f"(first {len(d.first)} shown)")
            print(f"{'cycle':>8}  {'field':<22}{'logged':>26}{'replayed':>26}")
            for x in d.first:
                print(f"{x['cycle']:>8}  {x['field']:<22}{_fmt(x['logged']):>26}{_fmt(x['replayed']):>26}")
            print("per field: " + ", ".join(f"{k} {v}" for k, v in d.per_field.items()))
    if res.get("events_log") is not None:
        if res["event_differences"] == 0:
            print(f"events: 0 differences over {res['events_logged']} events ({res['events_log']})")
        else:
            print(f"events: {res['event_differences']} differences ({res['events_logged']} logged, "
                  f"{res['events_replayed']} replayed); first: {res['first_event_difference']}")
    if res.get("whatif"):
        print()
        print(f"{'wheel':>5}{'rms dcmd [N-m]':>16}{'max dcmd [N-m]':>16}{'cycles':>8}"
              f"{'offset on [s]':>20}{'dither on [s]':>20}")
        print(f"{'':>5}{'':>16}{'':>16}{'':>8}{'logged':>10}{'replayed':>10}{'logged':>10}{'replayed':>10}")
        for r in res["whatif"]:
            print(f"{r['wheel']:>5}{r['rms_diff_nm']:>16.3e}{r['max_abs_diff_nm']:>16.3e}{r['cycles_differing']:>8}"
                  f"{r['offset_on_s_logged']:>10.1f}{r['offset_on_s_replayed']:>10.1f}"
                  f"{r['dither_on_s_logged']:>10.1f}{r['dither_on_s_replayed']:>10.1f}")
        print("note: open-loop replay: the logged inputs do not respond to the changed commands")
    if res.get("plot"):
        print(f"plot: {res['plot']}")
    if res.get("replayed_log"):
        print(f"replayed log: {res['replayed_log']}")
    if res.get("reference_updated"):
        print(f"reference updated: {res['reference_updated']}")
