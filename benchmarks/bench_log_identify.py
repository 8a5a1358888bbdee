"""Benchmark: friction identification from a 60 s coast-down, and telemetry log throughput.

    python benchmarks/bench_log_identify.py [--repeats N] [--records N] [--json]

1. ``identify``: the synthetic coast-down of tests/test_identify.py (Table 1 wheel, 30 rad/s, zero
   motor torque, 60 s at 100 Hz, 12-bit tach, 1 mN-m torque noise), all four parameters fitted
   from wrong start values; median / min / max wall time over ``--repeats`` runs (the compiled
   kernel is loaded by a warm-up run first, which is reported separately).
2. Log throughput: ``--records`` records (default 432,000 = 24 h at 5 Hz) of 40 columns (t_s, 3
   tach counts, 3 sign bits, a mode int, a bool, 31 floats) written with ``TelemetryLogWriter``
   (fsync every 50 rows, the default, and every 1000 rows) and read back with ``read_log``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rwdither.analysis.identification import identify  # noqa: E402
from rwdither.fsw import config  # noqa: E402
from rwdither.fsw.telemetry.log import TelemetryLogWriter
from rwdither.ground.logs import read_log  # noqa: E402
from rwdither.sim.wheel import WheelBatch, equilibrium_friction_nm  # noqa: E402


def coastdown(seed: int = 1993):
    base = config.load().wheel
    p = dataclasses.replace(base, inertia_kg_m2=0.043, viscous_nm_s_rad=0.009, beta1_per_nm_rad=12200.0,
                            beta2_nm=0.014, alpha=0.98, signum_rate_unit="rpm", friction_model="dahl")
    tf = config.load().tach_format()
    b = WheelBatch(p, 1, 30.0, dt_s=2.5e-4)
    rec = b.run(60.0, 0.0, record_every_s=0.01)
    t = np.r_[0.0, rec["t_s"]]
    w = np.r_[30.0, rec["rate_rad_s"][:, 0]]
    tr = np.r_[equilibrium_friction_nm(30.0, p) + p.viscous_nm_s_rad * 30.0, rec["reaction_torque_nm"][:, 0]]
    tr = tr + np.random.default_rng(seed).normal(0.0, 1e-3, tr.size)
    enc = [tf.encode(float(x)) for x in w]
    counts = np.array([c for c, _ in enc])
    sign = np.array([s for _, s in enc])
    start = dataclasses.replace(p, beta1_per_nm_rad=8000.0, beta2_nm=0.02, viscous_nm_s_rad=0.006, alpha=0.9)
    return t, (counts, sign, tf), tr, start


def bench_identify(repeats: int) -> dict:
    t, tach, tr, start = coastdown()
    t0 = time.perf_counter()
    r = identify(t, tach, tr, None, start)
    warm = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = identify(t, tach, tr, None, start)
        times.append(time.perf_counter() - t0)
    return {"samples": int(t.size), "first_run_s": warm, "median_s": statistics.median(times),
            "min_s": min(times), "max_s": max(times), "repeats": repeats, "nfev": r.nfev,
            "beta1": r.values["beta1"], "beta2": r.values["beta2"], "D": r.values["D"],
            "alpha": r.values["alpha"]}


COLUMNS = (["t_s"] + [f"tach_counts_{i}" for i in range(3)] + [f"tach_sign_{i}" for i in range(3)]
           + ["mode", "dither_on"] + [f"f{i:02d}" for i in range(31)])


def record_pool(n: int = 1000) -> list[dict]:
    rng = np.random.default_rng(5)
    pool = []
    for _ in range(n):
        r: dict = {"t_s": 0.0}
        for i in range(3):
            r[f"tach_counts_{i}"] = int(rng.integers(0, 4096))
            r[f"tach_sign_{i}"] = int(rng.integers(0, 2))
        r["mode"] = 2
        r["dither_on"] = bool(rng.integers(0, 2))
        for i in range(31):
            r[f"f{i:02d}"] = float(rng.normal(0.0, 10.0 ** rng.integers(-6, 3)))
        pool.append(r)
    return pool


def bench_log(records: int, fsync_every: int, tmpdir: str) -> dict:
    pool = record_pool()
    path = os.path.join(tmpdir, f"bench_{fsync_every}.csv")
    t0 = time.perf_counter()
    with TelemetryLogWriter(path, {"bench": True}, COLUMNS, fsync_every=fsync_every, overwrite=True) as w:
        for k in range(records):
            r = pool[k % len(pool)]
            r["t_s"] = k * 0.2
            w.write(r)
        fsyncs = w.counters["fsyncs"]
    t_write = time.perf_counter() - t0
    size = os.path.getsize(path)
    t0 = time.perf_counter()
    d = read_log(path)
    t_read = time.perf_counter() - t0
    assert d.n_records == records and len(d.columns) == len(COLUMNS)
    os.unlink(path)
    return {"records": records, "columns": len(COLUMNS), "fsync_every": fsync_every, "fsyncs": fsyncs,
            "file_mb": size / 1e6, "write_s": t_write, "write_records_per_s": records / t_write,
            "write_mb_per_s": size / 1e6 / t_write, "read_s": t_read,
            "read_records_per_s": records / t_read, "read_mb_per_s": size / 1e6 / t_read}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--records", type=int, default=432_000)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--dir", default=None, help="directory for the log files (default: a temp dir)")
    a = ap.parse_args(argv)
    ident = bench_identify(a.repeats)
    with tempfile.TemporaryDirectory(dir=a.dir) as tmp:
        logs = [bench_log(a.records, fe, tmp) for fe in (50, 1000)]
    out = {"identify": ident, "log": logs, "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}
    if a.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"identify, 60 s coast-down ({ident['samples']} samples, 4 params + w0), "
          f"{ident['repeats']} runs after a warm-up ({ident['first_run_s']:.2f} s):")
    print(f"  median {ident['median_s']:.3f} s   min {ident['min_s']:.3f} s   max {ident['max_s']:.3f} s   "
          f"nfev {ident['nfev']}")
    print(f"\nlog: {a.records} records x {len(COLUMNS)} columns")
    print(f"{'fsync_every':>11} {'fsyncs':>7} {'MB':>7} {'write s':>8} {'rec/s':>9} {'MB/s':>6} "
          f"{'read s':>7} {'rec/s':>9} {'MB/s':>6}")
    for r in logs:
        print(f"{r['fsync_every']:>11} {r['fsyncs']:>7} {r['file_mb']:>7.1f} {r['write_s']:>8.2f} "
              f"{r['write_records_per_s']:>9.0f} {r['write_mb_per_s']:>6.1f} {r['read_s']:>7.2f} "
              f"{r['read_records_per_s']:>9.0f} {r['read_mb_per_s']:>6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
