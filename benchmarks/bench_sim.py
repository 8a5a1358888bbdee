"""Benchmark: simulated seconds per wall second of the scenario, compiled kernels vs solve_ivp.

Measured side by side in one run, medians of --repeat:
  1. plant kernel alone (3 wheels + flexible vehicle, RK4 at plant.dt_s = 20 ms), commands held,
     one ``VehiclePlant.advance`` call per 0.2 s period;
  2. one full case (harness.simulation.run), no sink: the sweeps' unit of work, flown compiled
     (backends.population: sensors, flight code, drives and plant in one kernel) and, beside it,
     through ``FlightLoop`` cycle by cycle (``compiled=False``); and each with a telemetry + event log
     + checkpoint sink (what `sim` writes), the writers closed inside the timing;
  3. the whole default `rwdither sim` (six cases, fourteen figures, six logs) wall time;
  4. baseline: the same model (electronics dither, motor and speed limits included) with a
     plain-Python right-hand side integrated by scipy.integrate.solve_ivp (RK45, rtol 1e-8) over each
     0.2 s control period, the same flight code in the loop; ``baseline_max_state_diff`` is the largest
     state difference from the compiled loop after the baseline's run (they integrate the same thing).
Usage: python benchmarks/bench_sim.py [--repeat 3] [--baseline-s 20] [--json]
"""
import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from rwdither.fsw import config
from rwdither.fsw.interfaces import CycleInputs
from rwdither.harness.simulation import flight_loop, run
from rwdither.sim import kernels as K
from rwdither.sim.spacecraft import SimSpacecraft
from rwdither.sim.vehicle import VehiclePlant


def rhs_python(t, x, u, vp, wp):
    """Plain-Python port of sim.kernels._vehicle_deriv: u = (setpoints, dither amplitude, frequency, t0)."""
    cmd, damp, dfreq, dt0 = u
    qx, qy, qz, qw = x[0:4]
    w = x[4:7]
    eta, etad = x[7], x[8]
    w0 = vp[K.VP_W0]
    c3 = np.array([2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), qw * qw - qx * qx - qy * qy + qz * qz])
    r = w - w0 * c3
    v = np.array([qx, qy, qz])
    dq = np.concatenate([0.5 * (-np.cross(r, v) + qw * r), [-0.5 * r @ v]])
    dx = np.zeros(15)
    dx[0:4] = dq
    hd = np.zeros(3)
    for j in range(3):
        p = wp[j]
        wj, yj = x[9 + j], x[12 + j]
        d = damp[j] * math.sin(dfreq[j] * (t - dt0[j])) if damp[j] != 0.0 else 0.0
        tm = max(-p[K.WP_TMAX], min(p[K.WP_TMAX], cmd[j] + d))
        if abs(wj) >= p[K.WP_WMAX] and tm * wj > 0.0:
            tm = 0.0
        acc = (tm - yj - p[K.WP_D] * wj) / p[K.WP_J]
        u = p[K.WP_B2] - yj * math.tanh(p[K.WP_K] * wj)
        dx[9 + j] = acc
        dx[12 + j] = p[K.WP_B1] * wj * u * abs(u)
        hd[j] = p[K.WP_J] * acc
    inertia = vp[K.VP_I:K.VP_I + 3]
    delta = vp[K.VP_DELTA:K.VP_DELTA + 3]
    h = inertia * w + delta * etad + wp[:, K.WP_J] * x[9:12]
    rr = np.concatenate([-hd - np.cross(w, h), [-2 * vp[K.VP_ZETA] * vp[K.VP_OM] * etad - vp[K.VP_OM] ** 2 * eta]])
    acc = vp[K.VP_MINV:K.VP_MINV + 16].reshape(4, 4) @ rr
    dx[4:7] = acc[:3]
    dx[8] = acc[3]
    dx[7] = etad
    return dx


class SolveIvpBackend:
    """The simulated spacecraft's sensors and drives, integrated by solve_ivp between cycles."""

    def __init__(self, cfg):
        self.sc = SimSpacecraft(cfg)
        self.x = self.sc.plant.x[0].copy()
        self.vp, self.wp = self.sc.plant.vp[0], self.sc.plant.wp[0]
        self.done = False

    def sample(self, i, t_s):
        sc = self.sc
        sc.plant.x[0] = self.x
        sc.plant.t_s = t_s
        return CycleInputs(t_s, [sc.read_tach(0, j) for j in range(3)], sc.read_attitude(0))

    def apply(self, i, out):
        self.sc.seq += 1
        for j, c in enumerate(out.commands):
            self.sc.write_command(0, j, c)

    def advance(self, t_s, period_s):
        from scipy.integrate import solve_ivp
        sc = self.sc
        u = (sc.cmd[0].copy(), sc.damp[0].copy(), sc.dfreq[0].copy(), sc.dt0[0].copy())
        sol = solve_ivp(rhs_python, (t_s, t_s + period_s), self.x, args=(u, self.vp, self.wp), rtol=1e-8, atol=1e-12)
        self.x = sol.y[:, -1]
        self.x[:4] /= np.linalg.norm(self.x[:4])


def baseline(cfg, sim_s):
    """The same flight code through the one loop, the plant integrated by solve_ivp (RK45)."""
    be = SolveIvpBackend(cfg)
    loop = flight_loop(cfg, be, t0_s=0.0)
    t0 = time.perf_counter()
    loop.run(int(sim_s * cfg.controller.rate_hz))
    return sim_s / (time.perf_counter() - t0), be.x


def agreement(cfg, sim_s, x_baseline) -> float:
    """Largest state difference, compiled loop vs the solve_ivp baseline after ``sim_s`` (same flight code)."""
    from rwdither.harness.simulation import simulation_loop
    loop, be = simulation_loop(cfg, keep_truth=False)
    loop.run(int(sim_s * cfg.controller.rate_hz))
    return float(np.max(np.abs(be.sc.plant.x[0] - x_baseline)))


def case_with_log(cfg, compiled: bool = True) -> float:
    """One full case with a telemetry log, event log and checkpoint sink (what ``rwdither sim`` writes),
    until the log is closed."""
    from rwdither.fsw.telemetry.checkpoints import CheckpointWriter
    from rwdither.fsw.telemetry.events_log import EventLogWriter
    from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
    from rwdither.fsw.telemetry.recorder import LogSink, record_columns
    with tempfile.TemporaryDirectory() as d:
        w = TelemetryLogWriter(f"{d}/c.log.csv", make_meta(cfg), record_columns(3), fsync_every=1000)
        sink = LogSink(w, 3, EventLogWriter(f"{d}/c.events.csv"),
                       checkpoint_writer=CheckpointWriter(f"{d}/c.checkpoints.jsonl"))
        t0 = time.perf_counter()
        run(cfg, sinks=[[sink]], compiled=compiled)
        sink.close()
        dt = time.perf_counter() - t0
    return cfg.scenario.duration_s / dt


def timed_case(cfg, compiled: bool) -> float:
    t0 = time.perf_counter()
    run(cfg, compiled=compiled)
    return cfg.scenario.duration_s / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-s", type=float, default=20.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    c = config.load()
    cfg = c.with_case("offset_dither")
    run(cfg.with_overrides({"scenario": {"duration_s": 2.0}}))   # compile / load the kernels
    case_with_log(cfg.with_overrides({"scenario": {"duration_s": 2.0}}))
    plant, case, logged, loop, loop_logged, whole = [], [], [], [], [], []
    for _ in range(a.repeat):
        p = VehiclePlant(cfg)
        t0 = time.perf_counter()
        for _ in range(1500):
            p.advance(0.2, [0.01, -0.01, 0.0])
        plant.append(300.0 / (time.perf_counter() - t0))
        case.append(timed_case(cfg, True))
        logged.append(case_with_log(cfg, True))
        loop.append(timed_case(cfg, False))
        loop_logged.append(case_with_log(cfg, False))
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "sim", "--out", d], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            whole.append(time.perf_counter() - t0)
    runs = [baseline(cfg, a.baseline_s) for _ in range(max(1, a.repeat // 2))]
    base = [r[0] for r in runs]
    med = statistics.median
    res = {"baseline_max_state_diff": agreement(cfg, a.baseline_s, runs[0][1]),
           "plant_sim_s_per_wall_s": med(plant),
           "case_sim_s_per_wall_s": med(case),
           "case_with_log_sim_s_per_wall_s": med(logged),
           "loop_case_sim_s_per_wall_s": med(loop),
           "loop_case_with_log_sim_s_per_wall_s": med(loop_logged),
           "case_over_plant": med(case) / med(plant),
           "case_over_loop_case": med(case) / med(loop),
           "log_cost_ratio": med(case) / med(logged),
           "loop_log_cost_ratio": med(loop) / med(loop_logged),
           "solve_ivp_sim_s_per_wall_s": med(base),
           "speedup_case_over_solve_ivp": med(case) / med(base),
           "rwdither_sim_wall_s": med(whole), "repeat": a.repeat}
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print(f"{'measure':<44}{'median':>14}")
    for k, v in res.items():
        print(f"{k:<44}{v:>14.3g}" if k == "baseline_max_state_diff" or "ratio" in k or "_over_" in k
              else f"{k:<44}{v:>14.1f}")


if __name__ == "__main__":
    main()
