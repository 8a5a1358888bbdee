"""Benchmark: a compiled population against FlightLoop over more than 10^5 cycles, bit for bit.

Every case of the embedded configs (configs/paper.yaml, configs/robust.yaml) and ``--draws`` draws of
every embedded dispersion set, the full 1,500 s scenario, flown twice with a telemetry log, an event
log and checkpoints per vehicle: compiled (``backends.population``) and cycle by cycle through
``FlightLoop`` (``harness.simulation.run(..., compiled=False)``), one batch per controller rate.
Compared: the logs, event logs and checkpoints byte for byte, the truth arrays and the events; then
one compiled log (the adaptive case) is replayed with ``rwdither replay --diff``. Prints the cycles
compared, the differences found (the claim: 0) and both ways' wall times.

Usage: python benchmarks/bench_population_equivalence.py [--draws 3] [--seed 7] [--json]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rwdither.fsw import config
from rwdither.fsw.telemetry.checkpoints import CheckpointWriter
from rwdither.fsw.telemetry.events_log import EventLogWriter
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
from rwdither.fsw.telemetry.recorder import LogSink, record_columns
from rwdither.harness import montecarlo as mc
from rwdither.harness import simulation as sim

ROOT = Path(__file__).resolve().parents[1]
TRUTH = ("t_s", "att_err_rad", "att_err_max_rad", "body_rate_rad_s", "wheel_rate_rad_s", "wheel_rate_mean_rad_s",
         "reaction_torque_mean_nm", "modal", "cmd_torque_nm")


def population(draws: int, seed: int) -> list[tuple[str, config.Config]]:
    out = []
    for name in ("paper.yaml", "robust.yaml"):
        base = config.load(str(ROOT / "configs" / name))
        out += [(f"{name}:{c}", base.with_case(c)) for c in base.raw.get("cases") or {}]
    sets, _ = mc.embedded_sets()
    base = config.load()
    for set_name, disp in sets.items():
        case = "adaptive" if set_name == "drift" else "offset_dither"
        raw = mc.case_raw(base, case)
        for k in range(draws):
            spec = mc.RunSpec(case, k, raw, mc.draw(raw, disp, seed, k), mc.run_seed(seed, k))
            out.append((f"{set_name}[{k}]", mc.run_config(spec).with_overrides({"sensors": {"seed": spec.seed}})))
    return out


def fly(cfgs: list[config.Config], out: Path, compiled: bool) -> tuple[list, list[Path], float]:
    out.mkdir(parents=True, exist_ok=True)
    sinks, paths = [], []
    for i, c in enumerate(cfgs):
        p = out / f"v{i}.log.csv"
        w = TelemetryLogWriter(p, make_meta(c), record_columns(3), fsync_every=10_000)
        sinks.append(LogSink(w, 3, EventLogWriter(out / f"v{i}.events.csv"),
                             checkpoint_writer=CheckpointWriter(out / f"v{i}.checkpoints.jsonl")))
        paths.append(p)
    t0 = time.perf_counter()
    res = sim.run(cfgs, sinks=[[s] for s in sinks], compiled=compiled)
    for s in sinks:
        s.close()
    return res, paths, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    named = population(a.draws, a.seed)
    groups: dict[float, list] = {}
    for n, c in named:
        groups.setdefault(c.controller.rate_hz, []).append((n, c))
    sim.run(named[0][1].with_overrides({"scenario": {"duration_s": 2.0}}))       # load the kernels
    cycles = rows = diffs = 0
    wall = {"compiled_s": 0.0, "loop_s": 0.0}
    differing: list[str] = []
    replay_log = None
    with tempfile.TemporaryDirectory() as d:
        for rate, group in groups.items():
            cfgs = [c for _, c in group]
            ra, pa, wa = fly(cfgs, Path(d) / f"c{rate}", True)
            rb, pb, wb = fly(cfgs, Path(d) / f"l{rate}", False)
            wall["compiled_s"] += wa
            wall["loop_s"] += wb
            for (name, _), x, y, fa, fb in zip(group, ra, rb, pa, pb, strict=True):
                cycles += len(x.t_s)
                same = all(np.array_equal(getattr(x, f), getattr(y, f)) for f in TRUTH) and x.events == y.events
                for suffix in (".log.csv", ".events.csv", ".checkpoints.jsonl"):
                    qa, qb = (p.with_name(p.name.replace(".log.csv", suffix)) for p in (fa, fb))
                    same = same and qa.read_bytes() == qb.read_bytes()
                rows += fa.read_bytes().count(b"\n") - 3
                if not same:
                    diffs += 1
                    differing.append(name)
                if name == "paper.yaml:adaptive":
                    replay_log = fa
        rep = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "replay", str(replay_log), "--diff",
                              "--json"], capture_output=True, text=True)
        r = json.loads(rep.stdout) if rep.stdout.strip() else {}
    res = {"vehicles": len(named), "cycles_compared": cycles, "log_rows_compared": rows,
           "vehicles_differing": diffs, "differing": differing,
           "replay_of_compiled_adaptive_log": {"exit": rep.returncode, "differences": r.get("differences"),
                                               "event_differences": r.get("event_differences"),
                                               "cycles": r.get("cycles")},
           **wall, "loop_over_compiled": wall["loop_s"] / wall["compiled_s"]}
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:<36}{v}")
    return 0 if diffs == 0 and rep.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
