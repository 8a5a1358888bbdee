"""The coast-down, computed: the simulated coast to rest of one wheel (Fig. 3b), the alpha sensitivity
of its decay and frequency, and the linear model's decay time (the command: ``tools.coastdown``).

- ``simulate``: the wheel spins down from ``rate_rad_s`` with no motor torque; after it stops, the
  pre-sliding spring rings at the rest frequency;
- ``sensitivity``: decay time and frequency (``analysis.metrics.coastdown_metrics``) for each alpha
  and rate unit inside tanh, one batched run per unit;
- ``linear_decay_s``: the linear model's envelope to ``threshold`` beta2, ln(1/threshold)/(D/2J).
"""
from __future__ import annotations

import math

from rwdither.analysis.metrics import coastdown_metrics as analyze
from rwdither.fsw import config as cfgmod

ALPHAS = [0.0, 0.5, 0.88, 0.95, 0.98, 0.99, 0.995, 0.998, 0.999]
UNITS = ["rad_s", "rpm"]


def simulate(wheel, rate_rad_s: float, duration_s: float, dt_s: float = 5e-4, record_s: float = 0.002):
    from rwdither.sim.wheel import WheelBatch
    b = WheelBatch(wheel, 1, rate_rad_s, dt_s=dt_s)
    r = b.run(duration_s, record_every_s=record_s)
    return r["t_s"], r["rate_rad_s"][:, 0], r["reaction_torque_nm"][:, 0], r["motor_torque_nm"][:, 0]


def sensitivity(wheel, rate_rad_s: float, duration_s: float) -> list[dict]:
    """Decay time and frequency for each (alpha, unit): one batched run per unit."""
    from rwdither.sim.wheel import WheelBatch
    rows = []
    for unit in UNITS:
        plist = [cfgmod.WheelParams(**{**cfgmod.to_dict(wheel), "alpha": a, "signum_rate_unit": unit,
                                       "friction_model": "dahl"}) for a in ALPHAS]
        b = WheelBatch(plist, rate_rad_s=rate_rad_s, dt_s=5e-4)
        r = b.run(duration_s, record_every_s=0.002)
        for i, a in enumerate(ALPHAS):
            m = analyze(r["t_s"], r["rate_rad_s"][:, i], r["reaction_torque_nm"][:, i], wheel.beta2_nm)
            rows.append({"alpha": a, "unit": unit, "tanh_width_rad_s": 1.0 / plist[i].signum_scale, **m})
    return rows


def linear_decay_s(wheel, threshold: float = 0.03) -> float:
    """Seconds for the linear model's envelope (rate D/2J) to fall from beta2 to ``threshold`` beta2."""
    zeta_w = wheel.viscous_nm_s_rad / (2 * wheel.inertia_kg_m2)
    return math.log(1 / threshold) / zeta_w
