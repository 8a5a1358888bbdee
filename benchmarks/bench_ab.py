"""Side-by-side speed of two checkouts of the project (before/after a change), in one run.

    python benchmarks/bench_ab.py --a /path/to/venv-a/bin/python --b /path/to/venv-b/bin/python [--repeat 5]

Each round runs, in each interpreter (alternating A, B, A, B, ... so both see the same host load):
one full paper case (offset_dither, 1500 s at 5 Hz) through the simulation with no sink, the same
with a telemetry-log sink, and a sweep-style batch of 8 vehicles with no sink. Medians and the
B/A ratio of simulated seconds per wall second are printed. The snippet finds the simulation
entry point of either layout (``rwdither.harness.simulation.run`` or the older
``rwdither.tools.runner.run``).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess

SNIPPET = r'''
import json, sys, tempfile, time
from rwdither.fsw import config
try:
    from rwdither.harness.simulation import run
except ImportError:
    from rwdither.tools.runner import run
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
try:
    from rwdither.fsw.telemetry.channels import record_columns
except ImportError:
    from rwdither.fsw.app import record_columns
cfg = config.load().with_case("offset_dither")
run(cfg.with_overrides({"scenario": {"duration_s": 2.0}}))     # compile / warm caches
t0 = time.perf_counter(); run(cfg); case = cfg.scenario.duration_s / (time.perf_counter() - t0)
with tempfile.TemporaryDirectory() as d:
    w = TelemetryLogWriter(d + "/c.log.csv", make_meta(cfg), record_columns(3), fsync_every=1000)
    t0 = time.perf_counter(); run(cfg, record_sink=[w.write])
    logged = cfg.scenario.duration_s / (time.perf_counter() - t0)
    w.close()
batch = [cfg.with_overrides({"compensation": {"dither_amplitude_nm": 0.01 + 0.001 * i}}) for i in range(8)]
t0 = time.perf_counter(); run(batch); sweep = 8 * cfg.scenario.duration_s / (time.perf_counter() - t0)
print(json.dumps({"case": case, "case_with_log": logged, "sweep_8": sweep}))
'''


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--a", required=True, help="python of checkout A (before)")
    ap.add_argument("--b", required=True, help="python of checkout B (after)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res: dict[str, dict[str, list[float]]] = {"a": {}, "b": {}}
    for _ in range(args.repeat):
        for side in ("a", "b"):
            out = subprocess.run([getattr(args, side), "-c", SNIPPET], capture_output=True, text=True, check=True,
                                 cwd="/tmp")
            for k, v in json.loads(out.stdout.strip().splitlines()[-1]).items():
                res[side].setdefault(k, []).append(v)
    table = {k: {"a_median": statistics.median(res["a"][k]), "b_median": statistics.median(res["b"][k]),
                 "b_over_a": statistics.median(res["b"][k]) / statistics.median(res["a"][k])} for k in res["a"]}
    if args.json:
        print(json.dumps({"repeat": args.repeat, "simulated_s_per_wall_s": table}, indent=2))
        return
    print(f"{'simulated s per wall s':<24}{'A (before)':>12}{'B (after)':>12}{'B/A':>8}")
    for k, v in table.items():
        print(f"{k:<24}{v['a_median']:>12.0f}{v['b_median']:>12.0f}{v['b_over_a']:>8.2f}")


if __name__ == "__main__":
    main()
