"""``rwdither identify``: Dahl friction parameters of one wheel from a telemetry log or tach CSV.

    rwdither identify LOG [--wheel N] [--config CFG] [--fit beta1,beta2,D,alpha]
                          [--window T0:T1] [--write-config OUT.yaml] [--json] [--plot PNG]

LOG is a project log (``fsw.telemetry.log``) or a plain tach CSV (``TACH_CSV_DOC``). Columns:
``t_s``; ``tach_counts`` + ``tach_sign`` (or ``rate_rad_s``); ``reaction_torque_nm`` (the torque
sensor; ``torque_nm`` in a plain CSV); optional ``motor_torque_nm`` (absent = coast-down, 0).
With ``--wheel N`` every column but ``t_s`` carries the suffix ``_N``.

The wheel table (J, model form, start values) and the tach format come from ``--config``, else
from the config mapping recorded in the log's metadata, else from the embedded paper config.
A bad log, a missing column or unusable data print one message and exit with status 2.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from fsw import config as fconfig
from fsw.config import ConfigError
from fsw.telemetry.log import MAGIC_PREFIX, LogError, check_columns, read_log, read_tach_csv
from tools.identification import ALL_PARAMS, IdentError, IdentResult, identify


def register(subparsers) -> None:
    p = subparsers.add_parser("identify", help="identify wheel friction (Dahl) parameters from a log",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="telemetry log (rwdither-log v1) or plain tach CSV")
    p.add_argument("--wheel", type=int, default=None, metavar="N",
                   help="use the columns of wheel N (suffix _N)")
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
    return out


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
    units = {"beta1": "1/(N-m rad)", "beta2": "N-m", "D": "N-m-s/rad", "alpha": "-", "w0": "rad/s"}
    lines = [f"{'param':<7}{'value':>14}{'1-sigma':>13}{'relative':>10}{'start':>14}  unit",
             "-" * 70]
    for n in list(ALL_PARAMS) + ["w0"]:
        v = res.values[n]
        s = res.sigmas.get(n)
        rel = None if s is None or v == 0 else abs(s / v)
        s_txt = "fixed" if s is None else f"{s:.4g}"
        r_txt = "" if rel is None else f"{100 * rel:.3g} %"
        lines.append(f"{n:<7}{v:>14.6g}{s_txt:>13}{r_txt:>10}{res.initial[n]:>14.6g}  {units[n]}")
    lines.append("-" * 70)
    if res.rms_torque_residual_nm is not None:
        lines.append(f"rms torque residual {res.rms_torque_residual_nm:.4g} N-m")
    if res.rms_rate_residual_rad_s is not None:
        lines.append(f"rms rate residual   {res.rms_rate_residual_rad_s:.4g} rad/s "
                     f"(nonzero tach readings, bin centre)")
    lines.append(f"rate weighting: {res.rate_weighting}")
    for note in res.notes:
        lines.append(f"note: {note}")
    return "\n".join(lines)


def _plot(res: IdentResult, path: str, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = res.model
    t = m["t_s"]
    has_t = "torque_nm" in res.residuals
    fig, ax = plt.subplots(4 if has_t else 2, 1, figsize=(9, 10 if has_t else 5.5), sharex=True)
    ax = np.atleast_1d(ax)
    ax[0].plot(t, m["rate_meas_rad_s"], ".", ms=2, label="measured")
    ax[0].plot(t, m["rate_rad_s"], "-", lw=1, label="model")
    ax[0].set_ylabel("rate [rad/s]")
    ax[0].legend(loc="upper right")
    i = 1
    if has_t:
        meas = m["reaction_torque_nm"] + res.residuals["torque_nm"]
        ax[1].plot(t, meas, ".", ms=2, label="measured")
        ax[1].plot(t, m["reaction_torque_nm"], "-", lw=1, label="model")
        ax[1].set_ylabel("reaction torque [N-m]")
        ax[1].legend(loc="upper right")
        ax[2].plot(t, res.residuals["torque_nm"], ".", ms=2)
        ax[2].set_ylabel("torque residual [N-m]")
        i = 3
    ax[i].plot(t, res.residuals["rate_rad_s"], ".", ms=2)
    ax[i].set_ylabel("rate residual [rad/s]")
    ax[-1].set_xlabel("t [s] from the first sample")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _write_config(cfg, res: IdentResult, out: str, source: str) -> None:
    raw = copy.deepcopy(cfg.raw)
    wheel = raw["wheel"]
    wheel["beta1_per_nm_rad"] = float(res.values["beta1"])
    wheel["beta2_nm"] = float(res.values["beta2"])
    wheel["viscous_nm_s_rad"] = float(res.values["D"])
    wheel["alpha"] = float(res.values["alpha"])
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
    try:
        fit = [f.strip() for f in args.fit.split(",") if f.strip()]
        bad = [f for f in fit if f not in ALL_PARAMS]
        if bad or not fit:
            print(f"{prog}: --fit {args.fit!r}: choose from {', '.join(ALL_PARAMS)}", file=sys.stderr)
            return 2
        data, kind = _load_any(args.log)
        cols = _columns(data, kind, args.wheel)
        cfg, cfg_source = _pick_config(args, data.meta)
        sel = _window(args.window, data[cols["t"]])
        t = data[cols["t"]][sel]
        if cols["rate"] is None:
            rate = (data[cols["counts"]][sel], data[cols["sign"]][sel], cfg.tach_format())
        else:
            rate = data[cols["rate"]][sel]
        torque = data[cols["torque"]][sel] if cols["torque"] else None
        motor = data[cols["motor"]][sel] if cols["motor"] else None
        res = identify(t, rate, torque, motor, cfg.wheel, fit)
    except (LogError, IdentError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    except ConfigError as e:
        print(f"{prog}: config error: {e}", file=sys.stderr)
        return 2
    for w in data.warnings:
        print(f"{prog}: warning: {w}", file=sys.stderr)
    if args.plot:
        _plot(res, args.plot, f"{Path(args.log).name}"
              + ("" if args.wheel is None else f" wheel {args.wheel}"))
    if args.write_config:
        try:
            _write_config(cfg, res, args.write_config, Path(args.log).name)
        except ConfigError as e:
            print(f"{prog}: identified values do not make a valid config: {e}", file=sys.stderr)
            return 2
    if args.json:
        out = res.to_json()
        out.update({"log": str(args.log), "log_kind": kind, "wheel": args.wheel,
                    "config_source": cfg_source, "n_records": data.n_records,
                    "log_truncated": data.truncated, "columns": cols})
        print(json.dumps(out, indent=2))
    else:
        print(f"{args.log}: {data.n_records} records ({kind}), config: {cfg_source}")
        print(_table(res))
    return 0
