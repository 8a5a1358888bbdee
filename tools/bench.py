"""``rwdither bench CONFIG``: the paper's experiments on a wheel bench, with the same flight code.

The command line and reporting; the rigs, the bench loop, hardware in the loop and the experiments
are in ``rwdither.harness.bench`` (its docstring describes each experiment).
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path
from typing import Any

from rwdither.drivers.base import DriverError
from rwdither.fsw import config as cfgmod
from rwdither.fsw.config import ConfigError, build_table
from rwdither.fsw.errors import BenchFault, ExitCode
from rwdither.fsw.interfaces import Mode
from rwdither.harness import bench as hb
from rwdither.harness import sensors, wheels
from rwdither.harness.bench import (
    EXPERIMENTS,
    START_RATE_RAD_S,
    BenchParams,
    EmulatedRig,
    RealRig,
    Rig,
    default_log_paths,
    load_bench,
    log_paths_at,
)
from rwdither.harness.calibration import calibrate
from rwdither.tools import bench_plots
from rwdither.tools.cliutil import (
    PLANT_SET_HELP,
    dumps,
    fmt_value,
    held_log_records,
    input_file,
    number,
    out_dir,
    output_file,
    release,
    sensor_kind_arg,
)
from rwdither.tools.signals import EXIT_CODES, deferred, signal_name, stop_signals
from rwdither.tools.view import add_view_args, browser_view


def register(sub) -> None:
    p = sub.add_parser("bench", help="run the paper's experiments on a wheel bench (CAN or serial)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", help="bench config YAML (from `rwdither emulate --write-config`)")
    p.add_argument("--experiment", choices=EXPERIMENTS, default="reversal",
                   help="what to run (default reversal; docs/bench.md, \"Experiments\")")
    p.add_argument("--duration", type=float,
                   help="length of the measurement (s): coastdown the coast (default 40), reversal each of "
                        "its three ramps (default 40), dither-sweep the five dwells together (default 8 s "
                        "each, at least two dither periods), zero-crossing the HIL run (default 300); "
                        "spin-ups come on top")
    p.add_argument("--rate", type=float, default=None,
                   help="start rate (rad/s, > 0); default per experiment: coastdown "
                        f"{START_RATE_RAD_S['coastdown']:g}, reversal {START_RATE_RAD_S['reversal']:g}")
    p.add_argument("--start", type=float, default=700.0,
                   help="zero-crossing: mission time to hand over (s), within the scenario and before the "
                        "crossing (default 700)")
    p.add_argument("--case", default="offset_dither", help="zero-crossing: compensation case")
    p.add_argument("--emulated", choices=("can", "serial"), help="lockstep against an in-process emulator")
    p.add_argument("--plant-set", action="append", default=[], metavar="wheel.KEY=VALUE",
                   help="--emulated: " + PLANT_SET_HELP)
    p.add_argument("--wheel", default=None, metavar="PROFILE",
                   help="--emulated: the wheel product to emulate and drive (default: the config's "
                        "serial_wheel.profile / can.profile, else rw4-12 on serial, cia402 on can); "
                        "a real bench names it in its config")
    p.add_argument("--eds", metavar="FILE", default=None,
                   help="--emulated can: the drive's EDS; the emulated drive presents it with its defaults")
    p.add_argument("--sensor", type=sensor_kind_arg, default=None, metavar="KIND",
                   help=f"with --emulated: the emulated torque sensor's kind ({', '.join(sensors.names())}; "
                        f"default {sensors.DEFAULT_KIND}); a real bench reads torque_sensor.kind from its config")
    p.add_argument("--out", default="rwdither-out",
                   help="output directory for the logs, the raw CAN log and the figures (default rwdither-out)")
    p.add_argument("--log", metavar="PATH",
                   help="the experiment's telemetry log at PATH; further phases and the high-rate stream "
                        "beside it (run.log.csv -> run.hr.csv, run_1.log.csv, ...; docs/bench.md). "
                        "Default <out>/bench_<experiment>_<n>.log.csv / .hr.csv")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file named by --log")
    p.add_argument("--no-calibration", action="store_true",
                   help="skip the torque sensor's tare and sign/scale check before the experiment (its "
                        "offset and scale are then taken as configured; the logs' meta says so)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout (every digit)")
    p.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="publish every cycle live on a Foxglove WebSocket server at ws://HOST:PORT (default 8765; "
                        "0: any free port); --foxglove-host HOST (default 127.0.0.1), --foxglove-wait S: wait up to "
                        "S s for a client before the run and for the clients to leave after it (docs/viewing.md)")
    p.add_argument("--foxglove-host", default="127.0.0.1", metavar="HOST", help=argparse.SUPPRESS)
    p.add_argument("--foxglove-wait", type=float, default=0.0, metavar="S", help=argparse.SUPPRESS)
    add_view_args(p, "--view")
    p.set_defaults(func=main)


MAX_DURATION_S = 86400.0


def max_start_rate_rad_s(flight) -> tuple[float, str]:
    """The fastest start rate a spin-up can reach (harness.bench.spin_to: the torque limit against
    the wheel's coulomb friction and drag, D w + beta2 <= limit), and within the tach's full scale
    and the wheel's speed limit -> (rate, why that is the bound)."""
    w = flight.wheel
    lim = min(flight.controller.torque_limit_nm, w.motor_torque_limit_nm)
    bounds = [(flight.tach_format().full_scale_rad_s, "the tach's full scale"),
              (w.max_speed_rad_s, "the wheel's speed limit (wheel.max_speed_rpm)")]
    if w.viscous_nm_s_rad > 0:
        bounds.append((max(0.0, lim - w.beta2_nm) / w.viscous_nm_s_rad,
                       f"the fastest the wheel reaches: (torque limit {lim:g} N-m - beta2 {w.beta2_nm:g} N-m) / "
                       f"D {w.viscous_nm_s_rad:g} N-m-s/rad"))
    return min(bounds, key=lambda b: b[0])


def _check_args(args, flight) -> None:
    """Numbers the experiments can use (one line and exit 2 otherwise, never a traceback)."""
    period = 1.0 / flight.controller.rate_hz
    number(args.duration, "--duration", lo=2 * period, hi=MAX_DURATION_S)
    number(getattr(args, "foxglove_wait", 0.0), "--foxglove-wait", lo=0.0, hi=MAX_DURATION_S)
    if args.rate is not None:
        top, why = max_start_rate_rad_s(flight)
        if not args.rate <= top:
            raise ConfigError(f"--rate {args.rate:g}: must be <= {top:.4g} rad/s, {why}")
    if args.experiment == "zero-crossing":
        sc = flight.scenario
        dur = args.duration or 300.0
        number(args.start, "--start", lo=sc.t0_s, hi=sc.t0_s + sc.duration_s - dur)


def _checked_log_paths(paths, overwrite: bool, protect):
    """The log namer, refusing an existing file at a path the user named (``--log``)."""
    from rwdither.fsw.telemetry.checkpoints import checkpoints_path_for
    from rwdither.fsw.telemetry.events_log import events_path_for

    def named(n: int, phase: str = "") -> tuple[str, str]:
        rec, hr = paths(n, phase)
        for q in (rec, hr, events_path_for(rec), checkpoints_path_for(rec)):
            output_file(q, "--log", overwrite=overwrite, protect=protect)
        return rec, hr
    return named


def _calibration_log_paths(args, out: Path):
    """The calibration's logs: ``<out>/bench_calibration_<n>.log.csv`` / ``.hr.csv``, or
    beside ``--log run.log.csv``: ``run_calibration_<n>.log.csv`` / ``.hr.csv`` (``run.csv``:
    ``run_calibration_<n>.csv`` / ``.hr.csv``)."""
    if not args.log:
        return default_log_paths(out, "calibration")
    p = Path(args.log)
    if p.name.lower().endswith(".log.csv"):
        base, ext, hr_ext = p.name[:-len(".log.csv")], p.name[-len(".log.csv"):], ".hr.csv"
    else:
        base, ext = p.stem, p.suffix
        hr_ext = ".hr" + (ext or ".csv")

    def paths(n: int, phase: str = "") -> tuple[str, str]:
        b = f"{base}_calibration_{n}"
        return str(p.with_name(b + ext)), str(p.with_name(b + hr_ext))
    return _checked_log_paths(paths, args.overwrite, [args.config])


def main(args) -> int:
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0.0):
        raise ConfigError(f"--rate: must be a finite rate > 0 rad/s, got {args.rate:g}")
    input_file(args.config, "config")
    if getattr(args, "eds", None):
        input_file(args.eds, "--eds")
        if args.emulated != "can":
            raise ConfigError("--eds: applies to --emulated can (a real drive's EDS goes in the config's can.eds)")
        if getattr(args, "wheel", None) == "oresat":
            from rwdither.drivers.oresat_wheel import load_oresat_eds
            load_oresat_eds(args.eds, 0x3C)       # the emulated wheel's node; EdsError: one line, exit 2
        else:
            from rwdither.drivers.cia402 import load_eds
            load_eds(args.eds, 5)                 # the emulated drive's node; EdsError: one line, exit 2
    if args.log:
        output_file(args.log, "--log", overwrite=args.overwrite, protect=[args.config])
        from rwdither.fsw.telemetry.checkpoints import checkpoints_path_for
        from rwdither.fsw.telemetry.events_log import events_path_for
        first = log_paths_at(args.log)(1, "")
        for q in (*first, events_path_for(first[0]), checkpoints_path_for(first[0])):
            output_file(q, "--log", overwrite=args.overwrite, protect=[args.config])
    out = out_dir(args.out)
    if args.emulated:
        bench = load_bench(args.config) if args.config else {"bench": build_table(BenchParams, {}, "bench"),
                                                             "flight": cfgmod.load(), "raw": {}}
        _check_args(args, bench["flight"])
        eds = getattr(args, "eds", None) or ((bench["raw"].get("can") or {}).get("eds") or "")
        section = bench["raw"].get("can" if args.emulated == "can" else "serial_wheel") or {}
        profile = wheels.profile(getattr(args, "wheel", None) or section.get("profile"), args.emulated,
                                 "--wheel" if getattr(args, "wheel", None) else
                                 ("can.profile" if args.emulated == "can" else "serial_wheel.profile"))
        plant = wheels.plant_config(bench["flight"], args.plant_set)
        rig: Rig = EmulatedRig(bench["flight"], args.emulated, wheel_profile=profile,
                               plant_wheel=plant.wheel if args.plant_set else None,
                               can_log_path=bench["bench"].can_log or str(out / "bench_can.asc"), eds_path=eds,
                               sensor_kind=getattr(args, "sensor", None) or sensors.DEFAULT_KIND)
    else:
        if args.plant_set:
            raise ConfigError("--plant-set: applies to --emulated (a real bench's wheel is what it is)")
        if getattr(args, "wheel", None):
            raise ConfigError("--wheel: applies to --emulated; a real bench names its wheel in its config "
                              "(serial_wheel.profile, can.profile)")
        if getattr(args, "sensor", None):
            raise ConfigError("--sensor: applies to --emulated; a real bench takes torque_sensor.kind from its config")
        if not args.config:
            raise ConfigError("bench: a bench config is required (or --emulated can|serial)")
        bench = load_bench(args.config)
        _check_args(args, bench["flight"])
        rig = RealRig(bench, out)
    flight = bench["flight"]
    rig.log_files_for = (_checked_log_paths(log_paths_at(args.log), args.overwrite, [args.config]) if args.log
                         else default_log_paths(out, args.experiment))
    live = None
    if args.foxglove is not None:         # the live view: every phase's cycles and ticks (OSError: exit 2)
        from rwdither.ground.foxglove import bench_view
        try:
            live = bench_view(rig, args.foxglove_host, args.foxglove, hb.HR_COLUMNS, "rwdither bench")
        except OSError:
            rig.close()
            raise
    # the browser view (a port in use: the rig closed, one line, exit 2)
    view = browser_view(rig, args.view_host, args.view, f"bench {args.experiment}") if args.view is not None else None
    from rwdither.tools.progress import Progress
    bar = Progress(f"bench {args.experiment}", None, unit="s")
    state: dict[str, Any] = {"phase": None, "base": 0.0, "last": 0.0}
    stops: list = []                      # the run's StopSignal, once its block is entered

    def prog(s: dict) -> None:
        # one counter of bench seconds over all phases; the phase's state beside it
        loops = rig.loops or []
        phase = loops[-1].phase if loops else ""
        if phase != state["phase"]:
            state["phase"], state["base"] = phase, state["last"]
        state["last"] = state["base"] + s["t_s"]
        bar.update_to(state["last"], phase=phase, rate=f"{s['rate_rad_s']:+.3f} rad/s",
                      torque=f"{s['torque_nm'] * 1e3:+.2f} mN-m", mode=s["mode"], fault=s["fault"] or "-")
        for st in stops:
            st.check()                    # a stop whose own raise was lost (tools.signals.StopSignal.check)
    res = None
    calibration = None
    device_error = None
    stopped: int | None = None            # the signal that stopped the run (SIGINT, SIGTERM, SIGHUP)
    logs: list[str] = []
    with stop_signals() as stop, hb.throttled_warnings():
        stops.append(stop)
        try:
            # a device that fails to start is the one `device error` line below, not its log lines too
            if live is not None:
                live.await_client(args.foxglove_wait, "rwdither bench")
            with held_log_records() as held:
                rig.start()
            release(held)
            # the torque sensor's tare and sign/scale check, before any experiment (a failed check
            # raises CalibrationError: one line, exit 2, the wheel at rest and the logs closed)
            if args.no_calibration:
                if rig.sensor is not None:
                    rig.calibration = {"skipped": True}      # in the meta of every log
                    print("rwdither bench: torque sensor not calibrated (--no-calibration): its offset, "
                          "sign and scale are taken as configured", file=sys.stderr)
            else:
                calibration = calibrate(rig, flight, prog, _calibration_log_paths(args, out))
            fn = {"coastdown": hb.experiment_coastdown, "reversal": hb.experiment_reversal,
                  "dither-sweep": hb.experiment_dither_sweep}.get(args.experiment)
            if calibration is not None and calibration.get("backend_fault") is not None:
                res = _calibration_fault(rig)     # no experiment phase starts against the faulted device
            elif fn is not None:
                res = fn(rig, flight, args, prog)
            else:
                res = hb.experiment_zero_crossing(rig, flight, args, prog, args.case,
                                                  bench["bench"].hil_torque_source)
        except KeyboardInterrupt:         # Ctrl-C, SIGTERM, SIGHUP
            stopped = stop.which()
        except DriverError as e:          # the device failed to start or was lost beyond its own fault handling
            device_error = str(e)
        finally:
            with deferred():              # a second signal does not break into the clean-up
                rig.close()               # zero torque, then disable; the drive's own shutdown
                for lp in rig.loops or []:
                    lp.close_logs()
                    logs += getattr(lp, "log_paths", [])
                bar.close()
                if live is not None:          # what is queued, then the clients' time to leave
                    live.close(linger_s=0.0 if stopped is not None else args.foxglove_wait)
                if view is not None:
                    view.close()
    cal_loops = getattr(rig, "calibration_loops", None) or []
    all_logs = [p for lp in cal_loops for p in lp.log_paths] + logs
    if stopped is not None:
        word = "interrupted" if stopped == signal.SIGINT else "stopped"
        print(f"rwdither bench: {word} ({signal_name(stopped)}): torque zeroed, drive disabled; logs: "
              f"{', '.join(all_logs) or 'none'}", file=sys.stderr)
        return EXIT_CODES[signal.Signals(stopped)]
    if device_error:
        print(f"rwdither bench: device error: {device_error} (torque zeroed, drive disabled; logs: "
              f"{', '.join(all_logs) or 'none'})", file=sys.stderr)
        return ExitCode.DEVICE_ERROR
    if res is None:               # pragma: no cover - every way out above returns
        return ExitCode.INTERRUPTED
    loops = rig.loops or []
    lost = res.get("backend_fault")
    phases = [{"phase": lp.phase, "log": lp.log_paths[0], "hr": lp.log_paths[1]} for lp in loops if lp.log_paths]
    metrics = {**res["metrics"], "tick_slips": sum(lp.slips for lp in loops),
               "deadline_slips": sum(lp.control_slips for lp in loops),
               "max_lag_s": max((lp.max_lag_s for lp in loops), default=0.0),
               "log": next((ph["log"] for ph in phases if not ph["phase"].startswith("spin-up")),
                           phases[0]["log"] if phases else None),
               "logs": logs, "phases": phases,
               "event_logs": [lp.event_log_path for lp in loops if lp.event_log_path],
               "can_log": rig.can_log_path, "figures": bench_plots.figures(res, flight, args, out),
               "calibration": calibration}
    safe = [lp.phase for lp in [*cal_loops, *loops] if lp.fsw.mode == Mode.SAFE]
    metrics["ended_in_safe"] = safe
    for w in metrics.get("warnings") or []:
        print(f"rwdither bench: warning: {w}", file=sys.stderr)
    # crossed None: the run was cut short (not measured), whether it would have crossed is unknown
    if args.experiment == "zero-crossing" and metrics.get("crossed") is False:
        print(f"rwdither bench: the roll wheel did not cross zero in the HIL run (hand-over at {args.start:g} s, "
              f"{args.duration or 300.0:g} s): the crossing metrics do not apply", file=sys.stderr)
    if args.json:
        print(dumps({"experiment": args.experiment, **metrics}, indent=2))
    else:
        _print_table(args.experiment, metrics)
    if lost is not None:
        where = next((lp.phase for lp in [*cal_loops, *loops] if lp.backend_fault is not None), "-")
        kind = "device lost" if lost in hb.LOST_FAULTS else "the run ended in a fault: backend fault"
        msg = (f"{kind}: {lost} in phase {where!r}; the experiment ended there (torque zeroed, "
               f"drive disabled; metrics not measured); logs: {', '.join(all_logs) or 'none'}")
        # the metrics are printed; cli.main says the one line and maps the error to its exit code
        raise DriverError(msg) if lost in hb.LOST_FAULTS else BenchFault(msg)
    if safe or metrics.get("faults"):
        raise BenchFault(f"the run ended in a fault ({metrics.get('faults', 0)} faulted cycles; SAFE in: "
                         f"{', '.join(safe) or '-'})")
    return 0


def _calibration_fault(rig: Rig) -> dict:
    """The result of a session whose backend faulted during the calibration: no experiment ran."""
    loops = getattr(rig, "calibration_loops", None) or []
    fault = rig.backend_fault or next((lp.backend_fault for lp in loops if lp.backend_fault), None)
    return {"loop": None, "series": None, "result": None, "backend_fault": fault,
            "metrics": {"measured": False, "backend_fault": fault, "cycles": sum(len(lp.records) for lp in loops),
                        "faults": sum(lp.faults for lp in loops)}}


def _print_table(experiment: str, m: dict) -> None:
    """The metrics as tables, like the other commands (``--json`` for every digit)."""
    print(f"rwdither bench {experiment}")
    print()
    nested = {"cases", "sweep", "phases", "logs", "event_logs", "figures", "calibration"}
    scal = [(k, v) for k, v in m.items() if k not in nested and not isinstance(v, (dict, list))]
    width = max(len(k) for k, _ in [*scal, ("sensor_tare_spread_nm", 0)]) + 2
    for k, v in scal:
        print(f"{k:<{width}}{fmt_value(v)}")
    if m.get("ended_in_safe"):
        print(f"{'ended_in_safe':<{width}}{', '.join(m['ended_in_safe'])}")
    cal = m.get("calibration") or {}
    if cal.get("tare"):
        ta = cal["tare"]
        print(f"{'sensor_tare_nm':<{width}}{fmt_value(ta['offset_nm'])}")
        print(f"{'sensor_tare_spread_nm':<{width}}{fmt_value(ta['spread_nm'])}  "
              f"({ta['samples']} samples over {fmt_value(ta['duration_s'])} s at rest)")
    if cal.get("sensor_gain"):
        g = cal["sensor_gain"]
        print(f"{'sensor_gain':<{width}}{fmt_value(g['gain'])} +- {fmt_value(g['standard_error'])}  "
              f"({g['windows']} windows, against -J dw/dt)")
    for title, rows, _key in (("cases", [{"case": c, **v} for c, v in (m.get("cases") or {}).items()], "case"),
                             ("dither sweep", m.get("sweep") or [], None)):
        if not rows:
            continue
        cols = list(rows[0])
        print()
        print(title)
        w = [max(len(c), *(len(fmt_value(r.get(c))) for r in rows)) + 2 for c in cols]
        print("".join(f"{c:>{wi}}" for c, wi in zip(cols, w, strict=False)))
        for r in rows:
            print("".join(f"{fmt_value(r.get(c)):>{wi}}" for c, wi in zip(cols, w, strict=False)))
    print()
    for ph in [*cal.get("phases", []), *(m.get("phases") or [])]:
        if ph.get("log"):
            print(f"log ({ph['phase']}): {ph['log']}")
    if m.get("can_log"):
        print(f"CAN log: {m['can_log']}")
    if m.get("figures"):
        print("figures: " + ", ".join(m["figures"]))
