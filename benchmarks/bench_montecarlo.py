"""Monte Carlo throughput and scaling (docs/montecarlo.md, "Speed"). Run on demand:

    python3 benchmarks/bench_montecarlo.py [--runs 64] [--repeat 3] [--big N]

Side by side in one run:
- the single-case speed: one zero-crossing run (offset_dither, 1500 s) through ``harness.simulation.run``
  in this process, median of ``--repeat`` (simulated s per wall s);
- the same ``--runs``-run Monte Carlo (wheel dispersions, offset_dither) in this process, on a local
  Dask cluster of one worker and of two workers (kernels warm on every worker first);
- scaling efficiency = throughput with W workers / (W x single-case speed), and 2 workers against 1;
- with ``--big N``: an N-run Monte Carlo of the four paper cases on two local workers (the issue's
  1,000-run, 4-case goal: ``--big 1000``), its wall time.
Prints one JSON document.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from rwdither.fsw import config as cfgmod
from rwdither.harness import montecarlo as mc
from rwdither.harness import simulation


def single_case(repeat: int) -> float:
    cfg = cfgmod.load().with_case("offset_dither")
    simulation.run([cfg])                      # compile / load the kernels
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        simulation.run([cfg])
        walls.append(time.perf_counter() - t0)
    return cfg.scenario.duration_s / statistics.median(walls)


def mc_speed(runs: int, workers: int, cases=("offset_dither",)) -> tuple[float, float]:
    cfg = cfgmod.load()
    disp = mc.resolve_dispersions(None, "wheel")
    specs = mc.population({c: mc.case_raw(cfg, c) for c in cases}, disp, runs, 1)
    sim_s = sum(s.raw["scenario"]["duration_s"] for s in specs)
    if workers == 0:
        t0 = time.perf_counter()
        mc.execute(specs)
        wall = time.perf_counter() - t0
        return sim_s / wall, wall
    with mc.LocalDask(workers) as client:
        mc.warm_up(client)
        t0 = time.perf_counter()
        mc.execute(specs, client=client)
        wall = time.perf_counter() - t0
    return sim_s / wall, wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--big", type=int, default=0, help="also an N-run, 4-case Monte Carlo on 2 workers")
    a = ap.parse_args()
    single = single_case(a.repeat)
    out: dict = {"cpus": os.cpu_count(), "load_avg_1min_start": os.getloadavg()[0],
                 "single_case_sim_s_per_wall_s": single, "runs": a.runs}
    for w in (0, 1, 2):
        s, wall = mc_speed(a.runs, w)
        out[f"workers_{w}"] = {"sim_s_per_wall_s": s, "wall_s": wall,
                               "efficiency_vs_single_case": s / (max(1, w) * single)}
    out["scaling_2_over_1"] = out["workers_2"]["sim_s_per_wall_s"] / (2 * out["workers_1"]["sim_s_per_wall_s"])
    if a.big:
        s, wall = mc_speed(a.big, 2, cases=("uncompensated", "offset", "offset_dither", "offset_dither_fsw"))
        out["big"] = {"runs_per_case": a.big, "cases": 4, "workers": 2, "wall_s": wall, "sim_s_per_wall_s": s}
    out["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
