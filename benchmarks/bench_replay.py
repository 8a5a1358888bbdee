"""Replay speed, stage by stage, on a 24-hour 5 Hz telemetry log (432,000 cycles x 3 wheels).

    python benchmarks/bench_replay.py [--hours 24] [--repeat 3] [--json] [--keep PATH | --log PATH]
                                      [--baseline REV]

The log is made once (unless ``--log`` names one made before): a 60 s simulated run of the
offset+dither case (roll wheel through zero) gives 300 records of inputs; they are tiled to the
requested length with shifted times, sequence numbers and cycle numbers; the outputs of the tiled
log are then computed by one replay and written with the inputs (a self-consistent reference, so
``--diff`` must find 0 differences), with the flight state every 3000 records beside it
(``<stem>.checkpoints.jsonl``, as ``rwdither sim`` and ``bench`` write).

Stages, each timed ``--repeat`` times (the median is reported), every repetition in a fresh
process so each one starts cold alike:

- ``read_log``: the file into column arrays;
- ``backend_init``: ``backends.replay.ReplayBackend`` validating and converting the inputs;
- ``replay``: the flight code over every cycle (``harness.replay.replay_log``'s loop), in one piece;
- ``replay_pieces``: the same, outputs only, in pieces from the log's checkpoints on the usable
  cores (``harness.replay.replay_outputs``, what ``rwdither replay --diff`` runs); absent in code
  without it;
- ``diff_columns``: the bit-exact comparison over ``output_columns`` of replayed columns (the
  records turned into columns beforehand, not timed); absent in code that has no ``diff_columns``;
- ``diff_records``: the same comparison from the list of record dicts (what the command does
  with a list of records);
- ``cli_total``: the whole ``rwdither replay LOG --diff --json`` in-process, end to end.

``--baseline REV`` runs the same stages with the code of git revision ``REV`` too (its
packages exported with ``git archive`` into a temporary directory and put first on the import
path), alternating the two per repetition on the same log, and prints both side by side.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASE = "offset_dither_fsw"
STAGES = ["read_log", "backend_init", "replay", "replay_pieces", "diff_columns", "diff_records", "cli_total"]
PACKAGES = ["fsw", "drivers", "sim", "tools", "harness", "configs"]


def case_config():
    from rwdither.fsw import config
    return config.load().with_case(CASE).with_overrides(
        {"scenario": {"duration_s": 60.0, "t0_s": 700.0, "wheel_speed_rpm": [200.0, 1.5, 0.0]}})


def tiled_inputs(records: list[dict], n_cycles: int, period_s: float):
    """Tile one run's records to ``n_cycles`` with shifted times / seq / cycle numbers."""
    from rwdither.fsw.app import record_columns
    from rwdither.ground.logs import LogData
    cols = record_columns(3)
    base = {c: np.array([r[c] for r in records]) for c in cols}
    m = len(records)
    reps = -(-n_cycles // m)
    tile = np.repeat(np.arange(reps), m)[:n_cycles]
    data = {}
    for c in cols:
        a = np.tile(base[c], reps)[:n_cycles]
        if c in ("t_s", "att_t_s", "torque_sensor_t_s") or c.startswith("tach_t_s_"):
            a = np.where(a != -1.0, a + tile * (m * period_s), a)
        elif c in ("cycle", "att_seq", "torque_sensor_seq") or c.startswith("tach_seq_"):
            a = np.where(a != -1, a + tile * m, a)
        data[c] = a
    return LogData("<tiled>", {}, cols, data, n_cycles)


def make_log(path: Path, hours: float) -> tuple[int, float]:
    from rwdither.fsw.app import record_columns
    from rwdither.fsw.telemetry.checkpoints import CHECKPOINT_EVERY_CYCLES, checkpoints_path_for
    from rwdither.fsw.telemetry.log import make_meta
    from rwdither.ground.replay import CheckpointSink, write_records
    from rwdither.harness import simulation as runner
    from rwdither.harness.replay import replay_log
    cfg = case_config()
    t0 = time.perf_counter()
    rec = runner.run(cfg, keep_records=True)[0].records
    period = 1.0 / cfg.controller.rate_hz
    n = int(round(hours * 3600.0 / period))
    inputs = tiled_inputs(rec, n, period)
    ck = CheckpointSink(CHECKPOINT_EVERY_CYCLES)      # the flight state every 3000 records, as a sim log has
    run = replay_log(inputs, cfg, n_wheels=3, attitude=True, sinks=(ck,))   # outputs consistent with the inputs
    write_records(path, make_meta(cfg, case=CASE, kind="bench_replay_tiled"), record_columns(3), run.records)
    ck.write(checkpoints_path_for(path))
    return n, time.perf_counter() - t0


def stages_once(path: Path) -> dict:
    """One repetition of every stage on the log at ``path`` (in this process's code)."""
    from rwdither.backends.replay import ReplayBackend, wheel_count
    from rwdither.fsw import config
    from rwdither.fsw.app import output_columns
    from rwdither.ground import diff as gdiff
    from rwdither.ground.logs import read_log
    from rwdither.ground.replay import usable_cores
    from rwdither.harness import replay as rp
    from rwdither.tools import cli

    out: dict = {}
    t = time.perf_counter()
    ld = read_log(path)
    out["read_log"] = time.perf_counter() - t
    n = wheel_count(ld)
    cfg = config.from_mapping(ld.meta["config"])
    t = time.perf_counter()
    ReplayBackend(ld, n, torque_limit_nm=cfg.controller.torque_limit_nm)
    out["backend_init"] = time.perf_counter() - t
    run = rp.replay_log(ld, cfg, n_wheels=n)
    out["replay"] = run.wall_s
    if hasattr(rp, "replay_outputs"):
        from rwdither.fsw.telemetry.checkpoints import checkpoints_path_for, read_checkpoints
        cp = checkpoints_path_for(path)
        cps = read_checkpoints(cp).states if cp.exists() else {}
        t = time.perf_counter()
        pr = rp.replay_outputs(ld, cfg, n_wheels=n, checkpoints=cps, jobs=usable_cores())
        out["replay_pieces"] = time.perf_counter() - t
        out["pieces"] = [pc.as_dict() for pc in pr.pieces]
        del pr
    fields = output_columns(n)
    if hasattr(rp, "diff_columns"):
        cols = run.columns(fields) if hasattr(run, "columns") else \
            {f: np.array([r[f] for r in run.records], dtype=np.float64) for f in fields}
        t = time.perf_counter()
        d = gdiff.diff_columns(ld, cols, fields)
        out["diff_columns"] = time.perf_counter() - t
        out["differences_columns"] = d.differences
        del cols
    t = time.perf_counter()
    d = gdiff.diff_records(ld, run.records, fields)
    out["diff_records"] = time.perf_counter() - t
    out["differences"] = d.differences
    del run, ld
    buf = io.StringIO()
    t = time.perf_counter()
    with redirect_stdout(buf):
        rc = cli.main(["replay", str(path), "--diff", "--json"])
    out["cli_total"] = time.perf_counter() - t
    out["cli_rc"] = rc
    out["cli_differences"] = json.loads(buf.getvalue())["differences"]
    out["cycles"] = int(n and json.loads(buf.getvalue())["cycles"])
    return out


def export_rev(rev: str, dest: Path) -> Path:
    """The packages of git revision ``rev`` as an import root for ``rwdither.*`` (-> PYTHONPATH)."""
    src = dest / "src"
    src.mkdir(parents=True)
    tree = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", rev], check=True,
                          capture_output=True, text=True).stdout.split()
    have = [d for d in PACKAGES if d in tree]            # an older revision may lack harness/
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", rev, *have], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(src)], input=arch.stdout, check=True)
    pkg = dest / "pp" / "rwdither"
    pkg.mkdir(parents=True)
    for d in have:
        (pkg / d).symlink_to(src / d, target_is_directory=True)
    return dest / "pp"


def run_child(path: Path, pythonpath: str | None) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--stages-once", str(path)],
                       env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"bench child failed ({pythonpath or 'this tree'}):\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def medians(runs: list[dict]) -> dict:
    return {s: statistics.median(r[s] for r in runs) for s in STAGES if all(s in r for r in runs)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--keep", help="write the generated log here (default: a temporary directory)")
    g.add_argument("--log", help="time this log (one this benchmark made before) instead of making one")
    ap.add_argument("--baseline", metavar="REV", help="also time the code of this git revision, side by side")
    ap.add_argument("--stages-once", metavar="LOG", help=argparse.SUPPRESS)    # a child's one repetition
    a = ap.parse_args(argv)
    if a.stages_once:
        print(json.dumps(stages_once(Path(a.stages_once))))
        return 0
    with tempfile.TemporaryDirectory() as td:
        if a.log:
            path, t_make = Path(a.log), None
        else:
            path = Path(a.keep) if a.keep else Path(td) / "day.log.csv"
            _, t_make = make_log(path, a.hours)
        size = path.stat().st_size
        base_pp = str(export_rev(a.baseline, Path(td) / "baseline")) if a.baseline else None
        runs: dict[str, list[dict]] = {**({"baseline": []} if a.baseline else {}), "this": []}
        for _ in range(a.repeat):
            if a.baseline:
                runs["baseline"].append(run_child(path, base_pp))
            runs["this"].append(run_child(path, None))
    med = {k: medians(v) for k, v in runs.items()}
    n = runs["this"][0]["cycles"]
    res = {"cycles": n, "log_bytes": size, "make_s": t_make, "repeat": a.repeat, "baseline_rev": a.baseline,
           "median_s": med, "runs": runs, "python": sys.version.split()[0]}
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"replay benchmark: {n} cycles, log {size / 1e6:.1f} MB"
          + (f" (made in {t_make:.1f} s)" if t_make is not None else f" ({path})")
          + f"; median of {a.repeat}, each in a fresh process")
    names = list(runs)
    hdr = f"{'stage':<16}" + "".join(f"{('baseline ' + a.baseline if k == 'baseline' else 'this tree'):>22}"
                                     for k in names)
    print(hdr + (f"{'speed-up':>10}" if a.baseline else ""))
    for s in STAGES:
        cells = [med[k].get(s) for k in names]
        line = f"{s:<16}" + "".join(f"{c:>20.2f} s" if c is not None else f"{'-':>22}" for c in cells)
        if a.baseline and None not in cells and cells[1] > 0:
            line += f"{cells[0] / cells[1]:>9.1f}x"
        print(line)
    for k in names:
        r = runs[k][-1]
        totals = ", ".join(f"{x['cli_total']:.2f}" for x in runs[k])
        print(f"{k}: differences {r['differences']} (cli {r['cli_differences']}, exit {r['cli_rc']}); "
              f"cli_total runs {totals} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
