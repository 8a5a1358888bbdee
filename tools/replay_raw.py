"""``rwdither replay`` of a raw CAN log (``main_can``: its frames through the listen-only CAN driver
and a one-wheel flight code, ``harness.replay.replay_can``) or of a plain tach CSV
(``main_tach_csv``: one wheel's compensation, ``harness.replay.replay_tach_csv``): the results
printed and the commands written to a log in ``--out``. The command and its options:
``tools.replay``.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from rwdither.fsw import config as cfgmod
from rwdither.fsw.errors import ExitCode
from rwdither.ground.replay import ReplayInputError, write_records
from rwdither.harness.replay import replay_can, replay_tach_csv
from rwdither.tools.replay import REPLAY_SUFFIX


def main_can(args) -> int:
    """Send a raw CAN log onto a virtual bus, decode it with a ListenOnlyCanWheel, fly it."""
    from rwdither.drivers.canopen_wheel import can_params
    from rwdither.fsw.app import record_columns
    from rwdither.fsw.interfaces import Mode
    from rwdither.fsw.telemetry.log import make_meta

    if args.diff or args.update_reference:
        raise ReplayInputError(f"{args.log}: --diff/--update-reference apply to telemetry logs, not raw CAN "
                               f"logs (--out writes the replayed records as a telemetry log)")
    sets = cfgmod.parse_set(args.set) if args.set else {}
    can_set = sets.pop("can", {}) or {}
    params = can_params(can_set)
    cfg = cfgmod.load(args.config) if args.config else cfgmod.load()
    if sets:
        cfg = cfg.with_overrides(sets)
    bad = [n for n in args.other_node if not 1 <= n <= 127 or n == params.node_id]
    if bad:
        raise ReplayInputError(f"--other-node {bad[0]}: must be a CANopen node id 1-127 other than the drive's "
                               f"({params.node_id})")
    run = replay_can(args.log, cfg, params, channel=args.channel, realtime=args.realtime,
                     other_nodes=args.other_node)
    st, w, recs = run.stats, run.wheel, run.records
    c, lc = w.counters, w.listen_counters
    period = run.control_period_s
    cmd = [r["cmd_torque_nm_0"] for r in recs]
    safe = next((k for k, r in enumerate(recs) if r["mode"] == int(Mode.SAFE)), None)
    res = {"log": st.path, "kind": "can", "channel": st.channel, "messages": st.messages,
           "received": run.received, "complete": run.complete,
           "first_timestamp_s": st.first_timestamp_s, "last_timestamp_s": st.last_timestamp_s,
           "by_kind": st.by_kind, "reordered_frames": st.reordered, "wall_s": run.wall_s,
           "node_id": params.node_id,
           "decoded": {"received": run.received, "tpdo1": c["tpdo_rx"], "rpdo1": lc["rpdo"], "sync": lc["sync"],
                       "emcy": c["emcy"], "heartbeat": c["heartbeat_rx"], "malformed": c["malformed"],
                       "other": c["unexpected"] + c["error_frames"], "unexpected": c["unexpected"],
                       "error_frames": c["error_frames"], "nmt": lc["nmt"], "sdo_rx": lc["sdo_rx"],
                       "master_heartbeat": lc["master_heartbeat"], "other_nodes": lc["other_nodes"]},
           "tach_samples": run.tach_samples, "tach_rate_min_rad_s": run.tach_rate_min_rad_s,
           "tach_rate_max_rad_s": run.tach_rate_max_rad_s, "target_torque_max_abs_nm": run.target_torque_max_abs_nm,
           "emcy_codes": run.emcy_codes,
           "cycles": len(recs), "control_period_s": period, "sync_period_s": run.sync_period_s,
           "config_hash": cfg.hash, "drive_fault": w.fault,
           "fault_history": [{"t_s": t, "fault": f} for t, f in w.fault_history],
           "safe_from_cycle": safe,
           "in_window_cycles": int(sum(r["in_window_0"] for r in recs)),
           "offset_on_s": float(sum(1 for r in recs if r["offset_nm_0"] != 0.0) * period),
           "dither_on_s": float(sum(1 for r in recs if r["dither_enabled_0"] or r["dither_fsw_nm_0"] != 0.0) * period),
           "max_abs_cmd_nm": float(max((abs(x) for x in cmd), default=0.0)),
           "tach_rejects": recs[-1]["tach_rejects"] if recs else 0}
    warnings = []
    if run.sync_period_s and abs(run.sync_period_s * params.cycle_hz - 1.0) > 0.2:
        warnings.append(f"the log's SYNC period {run.sync_period_s:.4g} s is not can.cycle_hz "
                        f"{params.cycle_hz:g} Hz (was the log stamped on another time base?)")
    if not recs:
        warnings.append("no SYNC frame in the log: no drive cycle, the flight code did not run")
    res["warnings"] = warnings
    if args.out and recs:
        out = Path(args.out)
        lp = out / (Path(args.log).name.split(".")[0] + REPLAY_SUFFIX)
        meta = make_meta(cfg, kind="can_replay", source=str(args.log), attitude=False)
        res["output_log"] = str(write_records(lp, meta, record_columns(1), recs))
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        span = (st.last_timestamp_s or 0.0) - (st.first_timestamp_s or 0.0)
        print(f"rwdither replay: {st.messages} CAN frames ({span:.3f} s logged) of {st.path} onto virtual "
              f"channel {st.channel!r}; listen-only CAN driver handled {run.received}")
        for k, v in sorted(st.by_kind.items()):
            print(f"  {k:<24}{v:>8}")
        d = res["decoded"]
        print(f"node {params.node_id}: {d['tpdo1']} TPDO1 -> tach samples"
              + (f" ({res['tach_rate_min_rad_s']:.4g} .. {res['tach_rate_max_rad_s']:.4g} rad/s)"
                 if run.tach_samples else "")
              + f", {d['rpdo1']} RPDO1 targets"
              + (f" (max |torque| {res['target_torque_max_abs_nm']:.4g} N-m)" if d["rpdo1"] else "")
              + f", {d['emcy']} EMCY {' '.join(res['emcy_codes'])}, {d['heartbeat']} heartbeats, "
                f"{d['sync']} SYNC, {d['malformed']} malformed, {d['other']} other; "
                f"driver fault: {w.fault or 'none'}")
        print(f"flight code (config {cfg.hash}, one wheel, request 0): {res['cycles']} cycles of {period:g} s; "
              f"tach in window {res['in_window_cycles']} cycles, offset on {res['offset_on_s']:.1f} s, "
              f"dither on {res['dither_on_s']:.1f} s, max |cmd| {res['max_abs_cmd_nm']:.4g} N-m, "
              f"tach rejects {res['tach_rejects']}"
              + (f", SAFE from cycle {safe}" if safe is not None else ""))
        if res.get("output_log"):
            print(f"commands: {res['output_log']}")
    for wmsg in warnings:
        print(f"rwdither replay: warning: {wmsg}", file=sys.stderr)
    if not run.complete:
        print(f"rwdither replay: only {run.received} of {st.messages} frames reached the CAN driver",
              file=sys.stderr)
        return ExitCode.BAD_INPUT
    return 0


def main_tach_csv(args) -> int:
    from rwdither.fsw.app import record_columns
    from rwdither.fsw.telemetry.log import make_meta
    from rwdither.ground.logs import read_tach_csv

    if args.diff or args.update_reference:
        raise ReplayInputError(f"{args.log}: a plain tach CSV has no logged outputs to --diff or update "
                               f"(replay the log this run writes instead)")
    data = read_tach_csv(args.log)
    cfg = cfgmod.load(args.config) if args.config else cfgmod.load()
    if args.set:
        cfg = cfg.with_overrides(cfgmod.parse_set(args.set))
    out = Path(args.out or "rwdither-out")
    lp = out / (Path(args.log).name.split(".")[0] + REPLAY_SUFFIX)
    src, recs, wall_s = replay_tach_csv(data, cfg, realtime=args.realtime)
    meta = make_meta(cfg, kind="tach_csv_replay", source=str(args.log), attitude=False, tach_source=src.source)
    write_records(lp, meta, record_columns(1), recs)
    cmd = np.array([r["cmd_torque_nm_0"] for r in recs])
    t = np.asarray(src.times_s)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / cfg.controller.rate_hz
    res = {"log": str(args.log), "kind": "tach_csv", "cycles": len(recs), "tach_source": src.source,
           "config_hash": cfg.hash, "wall_s": wall_s, "output_log": str(lp),
           "in_window_cycles": int(sum(r["in_window_0"] for r in recs)),
           "offset_on_s": float(sum(1 for r in recs if r["offset_nm_0"] != 0.0) * period),
           "dither_on_s": float(sum(1 for r in recs if r["dither_enabled_0"] or r["dither_fsw_nm_0"] != 0.0)
                                * period),
           "max_abs_cmd_nm": float(np.max(np.abs(cmd))), "tach_rejects": recs[-1]["tach_rejects"],
           "sample_period_s": period, "control_period_s": 1.0 / cfg.controller.rate_hz}
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"rwdither replay: {res['cycles']} tach samples of {args.log} ({src.source}) through one wheel's "
          f"compensation (config {cfg.hash}, no attitude control)")
    print(f"  tach within the window: {res['in_window_cycles']} cycles; offset on {res['offset_on_s']:.1f} s, "
          f"dither on {res['dither_on_s']:.1f} s; max |cmd| {res['max_abs_cmd_nm']:.4g} N-m; "
          f"tach rejects {res['tach_rejects']}")
    if abs(period - res["control_period_s"]) > 0.01 * res["control_period_s"]:
        print(f"  note: samples every {period:.4g} s; the flight code is configured for "
              f"{cfg.controller.rate_hz:g} Hz (cycles run at the sample times)")
    print(f"commands: {lp}")
    return 0
