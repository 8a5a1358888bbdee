"""Replay speed: cycles per second for a 24-hour 5 Hz telemetry log (432,000 cycles).

    python benchmarks/bench_replay.py [--hours 24] [--repeat 3] [--json] [--keep PATH]

The log is made once: a 60 s simulated run of the offset+dither case (roll wheel through zero)
gives 300 records of inputs; they are tiled to the requested length with shifted times, sequence
numbers and cycle numbers; the outputs of the tiled log are then computed by one replay and
written with the inputs (a self-consistent reference, so ``--diff`` must find 0 differences).
Timed: ``read_log`` of the file, the replay (``tools.replay.replay_log``, median of ``--repeat``)
and the diff (``diff_records`` over ``output_columns``), and the whole ``rwdither replay --diff``
command in-process.
"""
from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import tempfile
import time
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rwdither.fsw import config  # noqa: E402
from rwdither.fsw.app import output_columns, record_columns  # noqa: E402
from rwdither.fsw.telemetry.log import LogData, make_meta, read_log  # noqa: E402
from rwdither.harness import simulation as runner  # noqa: E402
from rwdither.tools.replay import diff_records, replay_log, write_records  # noqa: E402

CASE = "offset_dither_fsw"


def case_config():
    return config.load().with_case(CASE).with_overrides(
        {"scenario": {"duration_s": 60.0, "t0_s": 700.0, "wheel_speed_rpm": [200.0, 1.5, 0.0]}})


def tiled_inputs(records: list[dict], n_cycles: int, period_s: float) -> LogData:
    """Tile one run's records to ``n_cycles`` with shifted times / seq / cycle numbers."""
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
    cfg = case_config()
    t0 = time.perf_counter()
    rec = runner.run(cfg, keep_records=True)[0].records
    period = 1.0 / cfg.controller.rate_hz
    n = int(round(hours * 3600.0 / period))
    inputs = tiled_inputs(rec, n, period)
    run = replay_log(inputs, cfg, n_wheels=3, attitude=True)   # outputs consistent with the inputs
    write_records(path, make_meta(cfg, case=CASE, kind="bench_replay_tiled"), record_columns(3), run.records)
    return n, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--keep", help="write the generated log here (default: a temporary directory)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as td:
        path = Path(a.keep) if a.keep else Path(td) / "day.log.csv"
        n, t_make = make_log(path, a.hours)
        size = path.stat().st_size
        t = time.perf_counter()
        ld = read_log(path)
        t_read = time.perf_counter() - t
        cfg = config.from_mapping(ld.meta["config"])
        walls = []
        for _ in range(a.repeat):
            run = replay_log(ld, cfg)
            walls.append(run.wall_s)
        t = time.perf_counter()
        d = diff_records(ld, run.records, output_columns(3))
        t_diff = time.perf_counter() - t
        from rwdither.tools import cli
        buf = io.StringIO()
        t = time.perf_counter()
        with redirect_stdout(buf):
            rc = cli.main(["replay", str(path), "--diff", "--json"])
        t_cli = time.perf_counter() - t
        cli_res = json.loads(buf.getvalue())
    med = statistics.median(walls)
    res = {"cycles": n, "log_bytes": size, "make_s": t_make, "read_log_s": t_read,
           "replay_s": walls, "replay_median_s": med, "replay_cycles_per_s": n / med,
           "diff_s": t_diff, "diff_cycles_per_s": n / t_diff, "differences": d.differences,
           "cli_diff_total_s": t_cli, "cli_rc": rc, "cli_differences": cli_res["differences"],
           "python": sys.version.split()[0]}
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"replay benchmark: {n} cycles ({a.hours:g} h at 5 Hz), log {size / 1e6:.1f} MB "
          f"(made in {t_make:.1f} s)")
    print(f"{'step':<34}{'wall [s]':>12}{'cycles/s':>14}")
    print(f"{'read_log':<34}{t_read:>12.2f}{n / t_read:>14.0f}")
    print(f"{'replay (median of ' + str(a.repeat) + ')':<34}{med:>12.2f}{n / med:>14.0f}")
    print(f"{'diff (output_columns, bit exact)':<34}{t_diff:>12.2f}{n / t_diff:>14.0f}")
    print(f"{'rwdither replay --diff (total)':<34}{t_cli:>12.2f}{n / t_cli:>14.0f}")
    print(f"differences: {d.differences} (cli: {cli_res['differences']}, exit {rc}); "
          f"replay runs: {', '.join(f'{w:.2f}' for w in walls)} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
