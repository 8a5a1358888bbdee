"""Benchmark: ``rwdither export`` of a flight-record log to MCAP and Parquet, and the read back.

    python benchmarks/bench_export.py [--hours H] [--json]

A synthetic flight record of three wheels (``record_columns(3)``, random values of each
channel's type) at 5 Hz for ``--hours`` hours (default 1: 18,000 records) is written with
``TelemetryLogWriter``; then read (``read_log``), exported to MCAP (four JSON messages a record)
and to Parquet, and each export read back and compared value for value. Reports wall times,
records per second and the files' sizes.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rwdither.fsw.telemetry.channels import channel, record_columns  # noqa: E402
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta  # noqa: E402
from rwdither.ground import export as ge  # noqa: E402


def write_log(path: Path, n: int, seed: int = 7) -> None:
    rng = np.random.default_rng(seed)
    cols = record_columns(3)
    data = {}
    for c in cols:
        data[c] = (rng.integers(0, 4096, n).tolist() if channel(c).kind is int else rng.normal(0, 1, n).tolist())
    data["t_s"] = (np.arange(n) * 0.2).tolist()
    data["cycle"] = list(range(n))
    with TelemetryLogWriter(path, make_meta(None, kind="sim"), cols, fsync_every=1000) as w:
        for row in zip(*(data[c] for c in cols), strict=True):
            w.write_row(row)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    n = int(round(a.hours * 3600 * 5))
    res: dict = {"records": n, "columns": len(record_columns(3))}
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "run.log.csv"
        write_log(p, n)
        res["csv_bytes"] = p.stat().st_size
        t = time.perf_counter()
        ex = ge.load(p)
        res["read_log_s"] = time.perf_counter() - t
        for fmt, out in (("mcap", Path(d) / "run.mcap"), ("parquet", Path(d) / "run.parquet")):
            t = time.perf_counter()
            ge.export(ex, fmt, out)
            dt = time.perf_counter() - t
            t = time.perf_counter()
            data = ge.read_mcap(out).data if fmt == "mcap" else ge.read_parquet(out)[2]
            rt = time.perf_counter() - t
            ok = all(np.array_equal(ex.log.data[c].view(np.int64) if ex.log.data[c].dtype.kind == "f"
                                    else ex.log.data[c], data[c].view(np.int64) if data[c].dtype.kind == "f"
                                    else data[c]) for c in ex.log.columns)
            res[fmt] = {"export_s": dt, "records_per_s": n / dt, "bytes": out.stat().st_size, "read_back_s": rt,
                        "exact": ok}
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{n} records x {res['columns']} columns, CSV {res['csv_bytes'] / 1e6:.1f} MB, "
              f"read_log {res['read_log_s']:.2f} s")
        for fmt in ("mcap", "parquet"):
            r = res[fmt]
            print(f"{fmt:8s} export {r['export_s']:.2f} s ({r['records_per_s']:,.0f} records/s), "
                  f"{r['bytes'] / 1e6:.1f} MB, read back {r['read_back_s']:.2f} s, exact: {r['exact']}")
    return 0 if all(res[f]["exact"] for f in ("mcap", "parquet")) else 1


if __name__ == "__main__":
    sys.exit(main())
