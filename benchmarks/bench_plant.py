"""Plant speed: simulated seconds per wall second of the compiled Dahl wheel kernel.

Cases (all a linear dither sweep C2 = beta2, gamma 0.25 -> 22 rad/s, from rest, Table 1 wheel):
  single      one wheel, one ``WheelBatch.run`` call, no recording
  single_rec  one wheel, recording every 5 ms (the dither-map sweep)
  model_5hz   one ``WheelModel`` advanced in 0.2 s calls (a 5 Hz device emulator's pattern)
  batch_1000  1000 wheels in one ``WheelBatch.run`` call, no recording

Each case is timed ``--repeats`` times after a compile/warm-up run; the table gives the median
(and min, max) of simulated seconds per wall second, wheel-seconds per wall second and ns per
wheel-step. Run: ``python benchmarks/bench_plant.py [--repeats 7] [--dt 0.0025] [--json]``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rwdither.fsw import config  # noqa: E402
from rwdither.sim.wheel import WheelBatch, WheelModel  # noqa: E402

G0, G1 = 0.25, 22.0


def _sweep_batch(p, n: int, sim_s: float, dt_s: float, record_every_s: float | None) -> None:
    b = WheelBatch(p, n, 0.0, dt_s=dt_s)
    b.y[:] = 0.0
    b.run(sim_s, 0.0, p.beta2_nm, G0, (G1 - G0) / sim_s, 0.0, record_every_s=record_every_s)


def _model_5hz(p, sim_s: float, dt_s: float) -> None:
    m = WheelModel(p, 0.0, dt_s=dt_s)
    period = 0.2
    for _k in range(int(round(sim_s / period))):
        # a fixed 22 rad/s electronics dither, as an emulated drive would run it
        m.advance(period, 0.0, p.beta2_nm, G1, 0.0)


def cases(p, dt_s: float, quick: bool) -> list[tuple[str, int, float, callable]]:
    f = 0.1 if quick else 1.0
    return [
        ("single", 1, 600.0 * f, lambda s: _sweep_batch(p, 1, s, dt_s, None)),
        ("single_rec", 1, 300.0 * f, lambda s: _sweep_batch(p, 1, s, dt_s, 5e-3)),
        ("model_5hz", 1, 120.0 * f, lambda s: _model_5hz(p, s, dt_s)),
        ("batch_1000", 1000, 20.0 * f, lambda s: _sweep_batch(p, 1000, s, dt_s, None)),
    ]


def run(repeats: int, dt_s: float, quick: bool) -> dict:
    p = config.load().wheel
    rows = []
    for name, n, sim_s, fn in cases(p, dt_s, quick):
        fn(min(sim_s, 1.0))                       # compile (cached) and warm up
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(sim_s)
            walls.append(time.perf_counter() - t0)
        rates = [sim_s / w for w in walls]
        med = statistics.median(rates)
        steps = round(sim_s / dt_s) * n
        rows.append({"case": name, "wheels": n, "sim_s": sim_s, "dt_s": dt_s, "repeats": repeats,
                     "wall_s_median": statistics.median(walls),
                     "sim_s_per_wall_s_median": med, "sim_s_per_wall_s_min": min(rates),
                     "sim_s_per_wall_s_max": max(rates),
                     "wheel_s_per_wall_s_median": med * n,
                     "ns_per_wheel_step_median": statistics.median(walls) / steps * 1e9})
    return {"benchmark": "plant", "rows": rows,
            "host": {"python": platform.python_version(), "machine": platform.machine(),
                     "cpus": os.cpu_count()}}


def table(res: dict) -> str:
    out = [f"{'case':<11} {'wheels':>6} {'sim s':>6} {'sim s/wall s':>13} {'(min..max)':>19} "
           f"{'wheel s/wall s':>14} {'ns/wheel-step':>13}"]
    for r in res["rows"]:
        out.append(f"{r['case']:<11} {r['wheels']:>6} {r['sim_s']:>6g} {r['sim_s_per_wall_s_median']:>13.0f} "
                   f"{'(' + format(r['sim_s_per_wall_s_min'], '.0f') + '..' + format(r['sim_s_per_wall_s_max'], '.0f') + ')':>19} "
                   f"{r['wheel_s_per_wall_s_median']:>14.0f} {r['ns_per_wheel_step_median']:>13.1f}")
    r0 = res["rows"][0]
    out.append(f"dt = {r0['dt_s']} s, median of {r0['repeats']} repeats, dither sweep "
               f"{G0}->{G1} rad/s, C2 = beta2; python {res['host']['python']}, {res['host']['cpus']} cpus")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--dt", type=float, default=2.5e-3, help="RK4 step (s), default 2.5 ms, the dither map's step")
    ap.add_argument("--quick", action="store_true", help="10x shorter runs")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    a = ap.parse_args(argv)
    if a.repeats < 1 or not a.dt > 0:
        ap.error("--repeats must be >= 1 and --dt > 0")
    res = run(a.repeats, a.dt, a.quick)
    print(json.dumps(res, indent=1) if a.json else table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
