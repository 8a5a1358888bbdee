"""``rwdither export LOG --format mcap|parquet``: a telemetry log for Foxglove, PlotJuggler and pandas.

The log (with its event log and, for a bench log, its high-rate stream beside it) as MCAP (JSON
channels with JSON schemas) or Parquet (typed columns; events and high-rate stream as files beside
it); docs/viewing.md, "Export to MCAP and Parquet". The logic is ``rwdither.ground.export``.
"""
from __future__ import annotations

import sys

from rwdither.tools.cliutil import dumps, input_file, output_file


def register(sub) -> None:
    p = sub.add_parser("export", help="export a telemetry log as MCAP (Foxglove, PlotJuggler) or Parquet (pandas)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("log", help="telemetry log (rwdither sim/bench --log); the events and high-rate stream "
                               "beside it go along")
    p.add_argument("--format", required=True, choices=("mcap", "parquet"), help="output format")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="output file (default: beside the log with the format's suffix: run.log.csv -> run.mcap / "
                        "run.parquet; Parquet writes run.events.parquet and run.hr.parquet beside it)")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--json", action="store_true", help="print what was written as JSON on stdout")
    p.set_defaults(func=main)


def main(args) -> int:
    from rwdither.ground import export as ge

    input_file(args.log, "log")
    ex = ge.load(args.log)              # LogError (a torn or corrupt log): one line, exit 2
    out = args.out if args.out is not None else ge.default_output(args.log, args.format)
    for q in ge.outputs_of(out, args.format, ex):
        output_file(q, "--out", overwrite=args.overwrite, protect=ex.sources)
    res = ge.export(ex, args.format, out)
    if args.json:
        print(dumps({"format": args.format, "sources": ex.sources, **res}, indent=2))
    else:
        counts = res.get("messages") or res.get("rows") or {}
        print(f"rwdither export: {', '.join(res['files'])} ({', '.join(f'{k} {v}' for k, v in counts.items())})",
              file=sys.stdout)
    return 0
