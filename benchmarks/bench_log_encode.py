"""Benchmark: a telemetry log written row by row against one written from column arrays.

    python benchmarks/bench_log_encode.py [--repeat N] [--case NAME] [--json]

The rows of a real case: ``rwdither.harness.simulation.run`` once with a ``ColumnSink(3)`` for the
configuration's ``--case`` (default ``offset_dither``: 1,500 s at 5 Hz, 7,500 rows of the 106
``record_columns(3)``), then the column arrays (int64 for ``channels.is_integer_column``, float64
otherwise). Timed, median of ``--repeat`` runs each, side by side, writing into a temp dir
(``fsync_every`` 50, the default; open and close included):

(a) ``rows``: ``TelemetryLogWriter.write_row`` per row (``encode_row`` + one ``os.write`` a row);
(b) ``arrays``: ``ground.encode.encode_rows`` + one ``write_encoded``.

Also the encoding alone (``encode_row`` joined against ``encode_rows``, no file), one block's
``write_encoded`` without its fsync (the page-cache write), the ratios, and whether the two files
are byte-identical (exit 1 if not). ``--json`` prints the figures as JSON.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rwdither.fsw import config  # noqa: E402
from rwdither.fsw.telemetry import channels  # noqa: E402
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta  # noqa: E402
from rwdither.fsw.telemetry.recorder import ColumnSink  # noqa: E402
from rwdither.ground import encode  # noqa: E402
from rwdither.harness import simulation  # noqa: E402


def case_rows(case: str) -> tuple[object, list[str], list[tuple], float]:
    cfg = config.load().with_case(case)
    sink = ColumnSink(3)
    t0 = time.perf_counter()
    simulation.run(cfg, sinks=[[sink]])
    return cfg, list(sink.columns), sink.rows, time.perf_counter() - t0


def median_s(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed runs of each way (median reported)")
    ap.add_argument("--case", default="offset_dither", help="configuration case whose rows are written")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)

    cfg, columns, rows, sim_s = case_rows(args.case)
    integer = [channels.is_integer_column(c) for c in columns]
    t0 = time.perf_counter()
    arrays = [np.array([r[k] for r in rows], dtype=np.int64 if integer[k] else np.float64)
              for k in range(len(columns))]
    arrays_s = time.perf_counter() - t0
    meta = make_meta(cfg, purpose="bench_log_encode")
    t0 = time.perf_counter()
    encode._arrow_exact()  # the one-time check of the Arrow path, kept out of the timings
    probe_s = time.perf_counter() - t0

    with tempfile.TemporaryDirectory(prefix="bench_log_encode_") as d:
        a_path, b_path = Path(d) / "rows.log.csv", Path(d) / "arrays.log.csv"

        def write_rows() -> None:
            with TelemetryLogWriter(a_path, meta, columns, overwrite=True) as w:
                for r in rows:
                    w.write_row(r)

        def write_arrays() -> None:
            with TelemetryLogWriter(b_path, meta, columns, overwrite=True) as w:
                w.write_encoded(encode.encode_rows(arrays, integer), len(rows))

        w0 = TelemetryLogWriter(Path(d) / "enc.log.csv", meta, columns, fsync_every=1 << 40)
        enc_rows_s = median_s(lambda: b"".join(w0.encode_row(r) for r in rows), args.repeat)
        enc_arrays_s = median_s(lambda: encode.encode_rows(arrays, integer), args.repeat)
        block = encode.encode_rows(arrays, integer)
        os_write_s = median_s(lambda: w0.write_encoded(block, len(rows)), args.repeat)  # no fsync
        w0.close()
        rows_s = median_s(write_rows, args.repeat)
        arrays_write_s = median_s(write_arrays, args.repeat)
        identical = a_path.read_bytes() == b_path.read_bytes()
        size = a_path.stat().st_size

    fig = {
        "case": args.case, "rows": len(rows), "columns": len(columns), "log_bytes": size,
        "simulation_s": round(sim_s, 3), "column_arrays_s": round(arrays_s, 4), "arrow_check_s": round(probe_s, 4),
        "repeat": args.repeat,
        "encode_rows_per_row_ms": round(enc_rows_s * 1e3, 2),
        "encode_arrays_ms": round(enc_arrays_s * 1e3, 2),
        "encode_ratio": round(enc_rows_s / enc_arrays_s, 2),
        "write_rows_ms": round(rows_s * 1e3, 2),
        "write_arrays_ms": round(arrays_write_s * 1e3, 2),
        "write_ratio": round(rows_s / arrays_write_s, 2),
        "write_encoded_without_fsync_ms": round(os_write_s * 1e3, 2),
        "arrow_path": encode._arrow_exact(),
        "byte_identical": identical,
    }
    if args.json:
        print(json.dumps(fig, indent=2))
    else:
        print(f"{args.case}: {len(rows)} rows x {len(columns)} columns, {size} bytes "
              f"(simulation {sim_s:.2f} s, column arrays {arrays_s * 1e3:.1f} ms, Arrow check {probe_s * 1e3:.1f} ms)")
        print(f"  medians of {args.repeat}:")
        print(f"  encode only  rows (encode_row)        {fig['encode_rows_per_row_ms']:8.1f} ms")
        print(f"               arrays (encode_rows)     {fig['encode_arrays_ms']:8.1f} ms"
              f"   ratio {fig['encode_ratio']:.1f}x")
        print(f"  log written  rows (write_row)         {fig['write_rows_ms']:8.1f} ms")
        print(f"               arrays (write_encoded)   {fig['write_arrays_ms']:8.1f} ms"
              f"   ratio {fig['write_ratio']:.1f}x")
        print(f"  of which the block's os.write (no fsync) {fig['write_encoded_without_fsync_ms']:5.1f} ms;"
              f" the rest is open, header, fsyncs, close")
        print(f"  Arrow path: {fig['arrow_path']}; files byte-identical: {identical}")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
