"""``rwdither identify``: Dahl friction parameters of one wheel from a telemetry log or tach CSV.

    rwdither identify LOG [--wheel N] [--config CFG] [--fit beta1,beta2,D,alpha]
                          [--window T0:T1] [--write-config OUT.yaml] [--json] [--plot PNG]

LOG is one of
- a flight-software log (``rwdither sim --log``, ``rwdither bench --log``: the per-cycle record of
  ``fsw.app.record_columns``). Wheel N's ``tach_counts_N``, ``tach_sign_N``; the motor torque the
  drive applied: ``cmd_torque_nm_N`` (the limited command, control-rate dither included) while
  ``enable_N``, plus the drive electronics' dither ``dither_amp_nm_N sin(dither_freq_rad_s_N (t -
  dither_t0_s_N))`` while ``dither_enabled_N``, evaluated inside the model's integration; the
  reaction torque ``torque_sensor_nm`` (samples with ``torque_sensor_status`` OK) for the bench
  wheel (the only wheel of a one-wheel log, the roll wheel 1 of a three-wheel log). ``--wheel N``
  picks the wheel (needed when the log has more than one);
- another project log (``rwdither coastdown --log``, a bench ``.hr.csv``) or a plain tach CSV
  (format below): ``t_s``; ``tach_counts`` + ``tach_sign`` (or ``rate_rad_s``);
  ``reaction_torque_nm`` (the torque sensor; ``torque_nm`` in a plain CSV); ``motor_torque_nm``
  (required in a project log; a plain CSV without it is a coast-down, 0, and a note says so).
  With ``--wheel N`` every column but ``t_s`` carries the suffix ``_N``.
  Signs: the reaction torque is what the vehicle feels, T_r = -J dw/dt (positive while a wheel
  spinning at positive rate slows down); a positive motor torque accelerates the wheel toward
  positive rate. identify checks the torque sensor's sign and scale against -J dw/dt from the tach.
  A replay log of an imported tach CSV or CAN log is refused: its commands were never applied.

alpha and its unit: the Dahl smoothing is tanh(k w) with k = c/(1 - alpha), c = 1 for w in rad/s
and 60/(2 pi) for w in rpm (``wheel.signum_rate_unit``). The fit works in whichever convention
can hold the data's k and prints the unit with the value (``alpha_rpm`` / ``alpha_rad_s``; JSON
``alpha_unit``); ``--write-config`` writes alpha with its ``signum_rate_unit``.

Refused (message, exit status 2, no config written): a wheel that never slides (beta2, D), a rate
span too small to separate D from beta2, a stop the motor drives rather than a coast into rest
(alpha), a torque sensor whose sign or scale disagrees with the tach.

The wheel table (J, model form, start values) and the tach format come from ``--config``, else
from the config mapping recorded in the log's metadata, else from the embedded paper config.
A bad log, a missing column or unusable data print one message and exit with status 2.
"""
from __future__ import annotations

import argparse
import copy
import json
import re
import sys
from pathlib import Path

import numpy as np
import yaml
from rwdither.analysis.identification import ALL_PARAMS, SIGMA_STAT_NOTE, IdentError, IdentResult, identify
from rwdither.fsw import config as fconfig
from rwdither.fsw.config import ConfigError
from rwdither.fsw.errors import ExitCode
from rwdither.fsw.telemetry.channels import wheel_column as W
from rwdither.fsw.telemetry.log import HEADER_LINES, MAGIC_PREFIX, LogError
from rwdither.ground.logs import TACH_CSV_DOC, check_columns, read_log, read_tach_csv


def register(subparsers) -> None:
    p = subparsers.add_parser("identify", help="identify wheel friction (Dahl) parameters from a log",
                              description=__doc__ + "\n" + TACH_CSV_DOC,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="telemetry log (rwdither-log v1) or plain tach CSV")
    p.add_argument("--wheel", type=int, default=None, metavar="N",
                   help="use the columns of wheel N (suffix _N; a flight log's wheels count from 0)")
    p.add_argument("--config", default=None, metavar="CFG",
                   help="config YAML (default: the log's recorded config, else the embedded one)")
    p.add_argument("--fit", default=",".join(ALL_PARAMS), metavar="LIST",
                   help="parameters to fit, comma separated (default: beta1,beta2,D,alpha)")
    p.add_argument("--write-config", default=None, metavar="OUT.yaml",
                   help="write the config with the identified wheel and compensation values")
    p.add_argument("--window", default=None, metavar="T0:T1",
                   help="use only the records with T0 <= t_s <= T1 (s, log time; either may be empty)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--plot", default=None, metavar="PNG", help="write a residual plot")
    p.set_defaults(func=run)


def _load_any(path: str):
    p = Path(path)
    try:
        with p.open("rb") as f:
            head = f.read(len(MAGIC_PREFIX))
    except OSError as e:
        raise LogError(f"{p}: cannot read: {e}") from e
    if head.decode("utf-8", "replace").startswith(MAGIC_PREFIX):
        return read_log(p), "log"
    return read_tach_csv(p), "tach_csv"


def _pick_config(args, meta: dict):
    if args.config:
        return fconfig.load(args.config), args.config
    if isinstance(meta.get("config"), dict):
        try:
            return fconfig.from_mapping(meta["config"]), "log metadata"
        except ConfigError as e:
            raise ConfigError(f"{args.log}: config recorded in the log metadata: {e}") from None
    return fconfig.load(), "embedded paper config"


_FLIGHT_CMD_RE = re.compile(r"^cmd_torque_nm_(\d+)$")
#: log kinds whose flight-software commands never reached a wheel (replays of imported data)
NOT_APPLIED_KINDS = ("tach_csv_replay", "can_replay")
BENCH_WHEEL_OF_3 = 1        # the roll wheel: the bench wheel of a three-wheel (zero-crossing) bench log


def _flight_wheels(data) -> list[int]:
    """Wheel indices of a flight-software record (``cmd_torque_nm_<i>`` columns); [] otherwise."""
    return sorted(int(m.group(1)) for c in data.columns if (m := _FLIGHT_CMD_RE.match(c)))


def _columns(data, kind: str, wheel: int | None) -> dict[str, str | None]:
    suf = "" if wheel is None else f"_{wheel}"
    cols = set(data.columns)
    out: dict[str, str | None] = {"t": "t_s"}
    if f"tach_counts{suf}" in cols or f"tach_sign{suf}" in cols:
        check_columns(data, ["t_s", f"tach_counts{suf}", f"tach_sign{suf}"])
        out["counts"], out["sign"], out["rate"] = f"tach_counts{suf}", f"tach_sign{suf}", None
    else:
        if f"rate_rad_s{suf}" not in cols:
            raise LogError(f"{data.path}: missing columns: need tach_counts{suf} + tach_sign{suf} "
                           f"or rate_rad_s{suf} (has: {', '.join(data.columns)})")
        check_columns(data, ["t_s", f"rate_rad_s{suf}"])
        out["counts"] = out["sign"] = None
        out["rate"] = f"rate_rad_s{suf}"
    torque = None
    for name in (f"reaction_torque_nm{suf}", f"torque_nm{suf}"):
        if name in cols:
            torque = name
            break
    out["torque"] = torque
    out["motor"] = f"motor_torque_nm{suf}" if f"motor_torque_nm{suf}" in cols else None
    if out["motor"] is None and kind == "log":
        # a project log records the motor torque; without it a driven run would be fitted as a
        # coast-down, so refuse rather than assume zero
        raise LogError(f"{data.path}: missing column motor_torque_nm{suf}: the motor torque of the "
                       f"wheel is needed (a flight-software log carries it as cmd_torque_nm_N)")
    return out


def _no_hr_dither(data, meta: dict) -> None:
    """A bench high-rate log's motor_torque_nm is the setpoint, without the electronics' dither."""
    if meta.get("kind") != "bench-high-rate":
        return
    comp = (meta.get("config") or {}).get("compensation") if isinstance(meta.get("config"), dict) else None
    if isinstance(comp, dict) and comp.get("dither") and comp.get("dither_placement") == "electronics":
        raise LogError(f"{data.path}: motor_torque_nm of a high-rate bench log is the setpoint without "
                       f"the drive electronics' dither, and this phase ran with compensation.dither "
                       f"(electronics): identify from the flight log beside it (.log.csv), whose "
                       f"dither_amp_nm_N, dither_freq_rad_s_N, dither_t0_s_N columns carry the dither")


def _command_delay(meta: dict, cfg) -> int:
    """Cycles between a logged command and the drive applying it (simulation backend only)."""
    if meta.get("kind") == "bench":
        return 0
    delay = cfg.controller.command_delay
    if isinstance(meta.get("config"), dict):
        try:
            delay = fconfig.from_mapping(meta["config"]).controller.command_delay
        except ConfigError:
            pass
    return 1 if delay == "one_cycle" else 0


def _flight_inputs(data, wheel: int | None, cfg, window: str | None) -> tuple[dict, dict, list[str]]:
    """Inputs of ``identify`` from a flight-software record, columns used, notes."""
    wheels = _flight_wheels(data)
    kind = data.meta.get("kind")
    if kind in NOT_APPLIED_KINDS:
        raise IdentError(f"{data.path}:2: a {kind} log (meta kind {kind!r}, source "
                         f"{data.meta.get('source', '?')}): its cmd_torque_nm_N were computed by the "
                         f"replay and never applied to the wheel, so they are not its motor torque; "
                         f"identify from the recorded source instead")
    if wheel is None:
        if len(wheels) != 1:
            raise LogError(f"{data.path}: a flight-software log of wheels "
                           f"{', '.join(map(str, wheels))}: choose one with --wheel N")
        wheel = wheels[0]
    n = str(wheel)
    need = ["t_s"] + [f"{c}_{n}" for c in ("tach_counts", "tach_sign", "tach_status", "cmd_torque_nm",
                                          "enable", "dither_enabled", "dither_amp_nm",
                                          "dither_freq_rad_s", "dither_t0_s")]
    check_columns(data, need)
    notes: list[str] = []
    t_all = np.asarray(data["t_s"], dtype=float)
    on = np.asarray(data[W("enable", n)]) != 0
    cmd = np.where(on, data[W("cmd_torque_nm", n)], 0.0).astype(float)
    d_on = on & (np.asarray(data[W("dither_enabled", n)]) != 0)
    amp = np.where(d_on, data[W("dither_amp_nm", n)], 0.0).astype(float)
    freq = np.where(d_on, data[W("dither_freq_rad_s", n)], 0.0).astype(float)
    t0 = np.where(d_on, data[W("dither_t0_s", n)], 0.0).astype(float)
    delay = _command_delay(data.meta, cfg)
    if delay:
        # the command logged at cycle k acts from cycle k+1 on; before the first, nothing acted
        cmd, amp, freq, t0 = (np.r_[0.0, x[:-1]] for x in (cmd, amp, freq, t0))
        notes.append("controller.command_delay one_cycle: each command applied from the next record on")
    # what the drive applied just before sample k (a sensor sample precedes the cycle's command)
    tm_at = np.full(t_all.size, np.nan)
    if t_all.size > 1:
        tm_at[1:] = cmd[:-1] + amp[:-1] * np.sin(freq[:-1] * (t_all[1:] - t0[:-1]))
    sel = _window(window, t_all)
    idx = np.flatnonzero(sel)
    counts = np.asarray(data[W("tach_counts", n)])
    status = np.asarray(data[W("tach_status", n)])
    bad = (status[idx] != 0) | (counts[idx] < 0)
    if bad.any():
        k = int(idx[np.argmax(bad)])
        raise LogError(f"{data.path}:{HEADER_LINES + k + 1}: wheel {n} has no valid tach sample "
                       f"(tach_status_{n} = {int(status[k])}, tach_counts_{n} = {int(counts[k])}); "
                       f"choose records without it with --window")
    sensor_wheel = wheels[0] if len(wheels) == 1 else BENCH_WHEEL_OF_3
    torque = None
    used = None
    ok = np.zeros(idx.size, dtype=bool)
    if "torque_sensor_nm" in data.columns:
        check_columns(data, ["torque_sensor_status"])
        ok = np.asarray(data["torque_sensor_status"])[idx] == 0
    if not ok.any():
        notes.append("no reaction-torque samples (torque_sensor_nm absent or torque_sensor_status "
                     "never OK): fitted from the tach and the motor torque")
    elif wheel == sensor_wheel:
        torque = np.where(ok, np.asarray(data["torque_sensor_nm"], dtype=float)[idx], np.nan)
        used = "torque_sensor_nm"
    else:
        notes.append(f"torque_sensor_nm measures wheel {sensor_wheel} (the bench wheel), "
                     f"not wheel {n}: not used")
    dither = None
    if np.any(amp[idx] != 0.0):
        dither = (amp[idx], freq[idx], t0[idx])
        notes.append("electronics dither (dither_amp_nm_N sin(dither_freq_rad_s_N (t - dither_t0_s_N))) "
                     "evaluated inside the model's integration from the logged command")
    inputs = {"t": t_all[idx], "rate": (counts[idx], np.asarray(data[W("tach_sign", n)])[idx],
                                        cfg.tach_format()),
              "torque": torque, "motor": cmd[idx], "dither": dither, "motor_at": tm_at[idx]}
    cols = {"t": "t_s", "counts": W("tach_counts", n), "sign": W("tach_sign", n), "rate": None,
            "torque": used, "motor": W("cmd_torque_nm", n),
            "dither": ([W("dither_amp_nm", n), W("dither_freq_rad_s", n), W("dither_t0_s", n)]
                       if dither is not None else None),
            "format": "flight-software record", "wheel": wheel}
    return inputs, cols, notes


def _window(spec: str | None, t: np.ndarray) -> np.ndarray:
    """Boolean row selection for ``--window T0:T1``."""
    if spec is None:
        return np.ones(t.size, dtype=bool)
    try:
        a, b = spec.split(":")
        t0 = float(a) if a.strip() else -np.inf
        t1 = float(b) if b.strip() else np.inf
    except ValueError:
        raise IdentError(f"--window {spec!r}: expected T0:T1 in seconds") from None
    return (t >= t0) & (t <= t1)


def _table(res: IdentResult) -> str:
    unit_txt = {"rpm": "- (tanh(k w), w in rpm)", "rad_s": "- (tanh(k w), w in rad/s)"}
    units = {"beta1": "1/(N-m rad)", "beta2": "N-m", "D": "N-m-s/rad",
             "alpha": unit_txt[res.alpha_unit], "w0": "rad/s"}
    head = f"{'param':<12} {'value':>13} {'sigma_stat':>11} {'relative':>10} {'start':>13}  unit"
    lines = [head, "-" * (len(head) + 20)]
    for n in list(ALL_PARAMS) + ["w0"]:
        v = res.values[n]
        s = res.sigmas.get(n)
        rel = res.relative_sigma(n) if n != "w0" else (None if s is None or v == 0 else abs(s / v))
        s_txt = "fixed" if s is None else f"{s:.4g}"
        r_txt = "" if rel is None else f"{100 * rel:.3g} %"
        if n in res.at_bound:
            r_txt = "at bound"
        label = f"alpha_{res.alpha_unit}" if n == "alpha" else n
        lines.append(f"{label:<12} {v:>13.6g} {s_txt:>11} {r_txt:>10} {res.initial[n]:>13.6g}  {units[n]}")
    lines.append("-" * (len(head) + 20))
    lines.append("relative: sigma_stat over the value (alpha: over 1 - alpha, the tanh width it sets)")
    lines.append(SIGMA_STAT_NOTE)
    if res.rms_torque_residual_nm is not None:
        lines.append(f"rms torque residual {res.rms_torque_residual_nm:.4g} N-m")
    if res.rms_rate_residual_rad_s is not None:
        lines.append(f"rms rate residual   {res.rms_rate_residual_rad_s:.4g} rad/s "
                     f"(nonzero tach readings, bin centre)")
    lines.append(f"rate weighting: {res.rate_weighting}")
    for note in res.notes:
        lines.append(f"note: {note}")
    return "\n".join(lines)


def _write_config(cfg, res: IdentResult, out: str, source: str) -> None:
    raw = copy.deepcopy(cfg.raw)
    wheel = raw["wheel"]
    wheel["beta1_per_nm_rad"] = float(res.values["beta1"])
    wheel["beta2_nm"] = float(res.values["beta2"])
    wheel["viscous_nm_s_rad"] = float(res.values["D"])
    wheel["alpha"] = float(res.values["alpha"])
    wheel["signum_rate_unit"] = res.alpha_unit
    comp = raw["compensation"]
    comp["offset_nm"] = float(res.values["beta2"])
    comp["coulomb_nm"] = float(res.values["beta2"])
    comp["viscous_nm_s_rad"] = float(res.values["D"])
    fconfig.from_mapping(raw)  # never write a table that would fail to load
    text = (f"# wheel friction identified from {source} (rwdither identify; fitted: "
            f"{', '.join(n for n in res.fitted if n != 'w0')})\n"
            + yaml.safe_dump(raw, sort_keys=False, default_flow_style=False))
    Path(out).write_text(text)


def run(args) -> int:
    prog = "rwdither identify"
    # a bad log, bad data or a bad config raises: tools.cli.main prints its one line (exit 2)
    fit = [f.strip() for f in args.fit.split(",") if f.strip()]
    bad = [f for f in fit if f not in ALL_PARAMS]
    if bad or not fit:
        print(f"{prog}: --fit {args.fit!r}: choose from {', '.join(ALL_PARAMS)}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    # the outputs checked before the fit: a bad path fails now, not after it (UsageError, exit 2)
    from rwdither.tools.cliutil import output_file
    for target, option in ((args.write_config, "--write-config"), (args.plot, "--plot")):
        if target:
            output_file(target, option, overwrite=True, protect=[args.log, args.config])
    data, kind = _load_any(args.log)
    notes: list[str] = []
    if kind == "log" and _flight_wheels(data):
        cfg, cfg_source = _pick_config(args, data.meta)
        inp, cols, notes = _flight_inputs(data, args.wheel, cfg, args.window)
        t, rate, torque, motor = inp["t"], inp["rate"], inp["torque"], inp["motor"]
        extra = {"dither": inp["dither"], "motor_torque_at_sample_nm": inp["motor_at"]}
    else:
        cols = _columns(data, kind, args.wheel)
        _no_hr_dither(data, data.meta)
        cfg, cfg_source = _pick_config(args, data.meta)
        sel = _window(args.window, data[cols["t"]])
        t = data[cols["t"]][sel]
        if cols["rate"] is None:
            rate = (data[cols["counts"]][sel], data[cols["sign"]][sel], cfg.tach_format())
        else:
            rate = data[cols["rate"]][sel]
        torque = data[cols["torque"]][sel] if cols["torque"] else None
        motor = data[cols["motor"]][sel] if cols["motor"] else None
        if motor is None:
            notes.append("no motor_torque_nm column: motor torque taken as zero (a coast-down)")
        extra = {}
    try:
        res = identify(t, rate, torque, motor, cfg.wheel, fit, **extra)
    except IdentError as e:
        raise IdentError(f"{args.log}: {e}"
                         + ("" if args.wheel is None else f" (wheel {args.wheel})")) from None
    res.notes.extend(notes)
    for w in data.warnings:
        print(f"{prog}: warning: {w}", file=sys.stderr)
    # the results first: a file that then fails to be written leaves them on stdout
    if args.json:
        out = res.to_json()
        out.update({"log": str(args.log), "log_kind": kind, "wheel": args.wheel,
                    "config_source": cfg_source, "n_records": data.n_records,
                    "log_truncated": data.truncated, "columns": cols})
        print(json.dumps(out, indent=2))
    else:
        print(f"{args.log}: {data.n_records} records ({kind}), config: {cfg_source}")
        print(_table(res))
    sys.stdout.flush()
    if args.plot:
        from rwdither.tools import identify_plots
        identify_plots.plot(res, args.plot, f"{Path(args.log).name}"
              + ("" if args.wheel is None else f" wheel {args.wheel}"))
    if args.write_config:
        try:
            _write_config(cfg, res, args.write_config, Path(args.log).name)
        except ConfigError as e:
            raise IdentError(f"identified values do not make a valid config: {e}") from None
    return 0
