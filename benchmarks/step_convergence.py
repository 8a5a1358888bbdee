"""The accuracy side of the plant's speed: the scenario's error against a fine-step reference.

For each RK4 step (plant.dt_s) the full paper scenario is run per case and compared with the same
case at 1.25 ms: the largest attitude-error difference (relative to the largest attitude error),
wheel-rate difference (rad/s, and in tach LSBs), mean reaction-torque difference, the metrics, and
the case's simulated seconds per wall second. A last row per case is the closed loop's own
sensitivity: the reference step with the pitch wheel started 1e-5 rad/s off zero. The default
step (20 ms) is chosen from this table (docs/physics.md, "Integration").
Usage: python benchmarks/step_convergence.py [--cases offset_dither uncompensated] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rwdither.fsw import config  # noqa: E402
from rwdither.harness.simulation import run  # noqa: E402

STEPS_S = (0.005, 0.01, 0.02, 0.04)
REF_S = 0.00125
PERTURB_RAD_S = 1e-5


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="+", default=["offset_dither", "offset_dither_fsw", "uncompensated"])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    base = config.load()
    lsb = base.tach_format().lsb_rad_s
    run(base.with_case(a.cases[0]).with_overrides({"scenario": {"duration_s": 2.0}}))   # compile
    rows = []
    for case in a.cases:
        c = base.with_case(case)
        ref = run(c.with_overrides({"plant": {"dt_s": REF_S}}))[0]
        perturbed = {"plant": {"dt_s": REF_S}, "scenario": {"wheel_speed_rpm": [
            c.scenario.wheel_speed_rpm[0], c.scenario.wheel_speed_rpm[1], PERTURB_RAD_S * 60.0 / (2.0 * np.pi)]}}
        for dt in STEPS_S + ("perturbed",):
            t0 = time.perf_counter()
            r = run(c.with_overrides(perturbed if dt == "perturbed" else {"plant": {"dt_s": dt}}))[0]
            wall = time.perf_counter() - t0
            ew = float(np.max(np.abs(r.wheel_rate_rad_s - ref.wheel_rate_rad_s)))
            rows.append({
                "case": case, "dt_s": dt,
                "att_err_rel": float(np.max(np.abs(r.att_err_rad - ref.att_err_rad)) / np.max(np.abs(ref.att_err_rad))),
                "wheel_rate_err_rad_s": ew, "wheel_rate_err_lsb": ew / lsb,
                "reaction_torque_err_nm": float(np.max(np.abs(r.reaction_torque_mean_nm - ref.reaction_torque_mean_nm))),
                "peak_roll_error_arcsec": r.metrics["peak_roll_error_arcsec"],
                "peak_ref_arcsec": ref.metrics["peak_roll_error_arcsec"],
                "stuck_s": r.metrics["stuck_s"], "stuck_ref_s": ref.metrics["stuck_s"],
                "sim_s_per_wall_s": c.scenario.duration_s / wall})
            print(f"{case} {dt} s done", file=sys.stderr, flush=True)
    if a.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'case':<19}{'dt [ms]':>8}{'att err rel':>13}{'wheel err [LSB]':>17}{'T_r err [N-m]':>15}"
          f"{'peak [arcsec]':>15}{'stuck [s]':>11}{'sim s/wall s':>14}")
    for r in rows:
        dt = "+1e-5" if r["dt_s"] == "perturbed" else f"{r['dt_s'] * 1e3:.1f}"
        print(f"{r['case']:<19}{dt:>8}{r['att_err_rel']:>13.1e}{r['wheel_rate_err_lsb']:>17.1e}"
              f"{r['reaction_torque_err_nm']:>15.1e}{r['peak_roll_error_arcsec']:>9.3f}/{r['peak_ref_arcsec']:.3f}"
              f"{r['stuck_s']:>6.1f}/{r['stuck_ref_s']:.1f}{r['sim_s_per_wall_s']:>10.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
