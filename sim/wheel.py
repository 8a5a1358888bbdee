"""Reaction wheel plant: Dahl rolling solid friction (paper Eq. 3, sign-preserving), viscous drag,
motor torque and speed limits.

Equations (our sign convention, stated once in ``fsw.interfaces``)::

    J dw/dt = T_m - y - D w                          (T_m: motor torque; paper: T_a = -T_m)
    dy/dt   = beta1 * w * u * |u|,   u = beta2 - y * tanh(k w),   k = 1/(1 - alpha)

``dahl_literal`` integrates the printed ``beta1 * w * u**2`` instead, which loses the sign of the
restoring term and runs away once ``y * tanh(k w) > beta2`` (see tests/test_wheel.py and
docs/physics.md). ``coulomb`` is the textbook wheel: ``y = beta2 * tanh(w / w_s)`` plus ``D w``,
``w_s = coulomb_smoothing_rad_s``; its tanh is stiff near zero rate, so the kernels sub-step it
(:func:`rk4_substeps`; docs/physics.md, "Coulomb option").
The vehicle feels ``T_r = -J dw/dt`` (what a bench reaction-torque sensor measures).
"""
from __future__ import annotations

import math

import numpy as np
from rwdither.fsw.config import WheelParams
from rwdither.sim import kernels as K

MODEL_CODES = {"dahl": K.DAHL, "dahl_literal": K.DAHL_LITERAL, "coulomb": K.COULOMB}


def param_row(p: WheelParams) -> np.ndarray:
    """Pack a validated wheel table into the kernel's parameter row."""
    row = np.empty(K.N_WP)
    row[K.WP_J] = p.inertia_kg_m2
    row[K.WP_D] = p.viscous_nm_s_rad
    row[K.WP_B1] = p.beta1_per_nm_rad
    row[K.WP_B2] = p.beta2_nm
    row[K.WP_K] = p.signum_scale
    row[K.WP_TMAX] = p.motor_torque_limit_nm
    row[K.WP_WMAX] = p.max_speed_rad_s
    row[K.WP_MODEL] = MODEL_CODES[p.friction_model]
    row[K.WP_CSMOOTH] = p.coulomb_smoothing_rad_s
    return row


def equilibrium_friction_nm(rate_rad_s: float, p: WheelParams) -> float:
    """Steady sliding friction at constant rate.

    Dahl: u = 0, so y = beta2 / tanh(k w) (-> beta2*sign(w) well above the smoothing width; it
    grows without bound as w -> 0); coulomb: beta2 * tanh(w / w_s). At w = 0: 0 (unstrained).
    """
    if p.friction_model == "coulomb":
        return p.beta2_nm * math.tanh(rate_rad_s / p.coulomb_smoothing_rad_s)
    th = math.tanh(p.signum_scale * rate_rad_s)
    if abs(th) < 1e-12:
        return 0.0
    return p.beta2_nm / th


def initial_friction_nm(rate_rad_s: float, p: WheelParams) -> float:
    """The friction state a run starts in (not y = 0, which is unphysical at speed and stiff).

    While sliding (``|tanh(k w)| >= 0.5``, at most 2 beta2) it is the sliding equilibrium. Closer
    to rest the steady value grows without bound and is never reached from rest, so the start is
    the bounded, partially strained ``beta2 * tanh(k w)`` (0 at rest).
    """
    if p.friction_model == "coulomb":
        return equilibrium_friction_nm(rate_rad_s, p)
    th = math.tanh(p.signum_scale * rate_rad_s)
    if abs(th) >= 0.5:
        return p.beta2_nm / th
    return p.beta2_nm * th


def rk4_substeps(p: WheelParams, dt_s: float) -> int:
    """RK4 sub-steps the plant takes per ``dt_s`` step for this wheel (``kernels.substeps``): 1 for
    the Dahl models; for coulomb the fewest with ``h (beta2 / w_s + D) / J <= 0.5``."""
    return int(K.substeps(float(dt_s), param_row(p)))


def eigenvalues(p: WheelParams) -> np.ndarray:
    """Eq. 7: roots of lambda^2 + (D/J) lambda + beta1 beta2^2 / J = 0 (rad/s)."""
    return np.roots([1.0, p.viscous_nm_s_rad / p.inertia_kg_m2,
                     p.beta1_per_nm_rad * p.beta2_nm ** 2 / p.inertia_kg_m2])


class WheelBatch:
    """N independent wheels on a fixed base, stepped together by the compiled kernel.

    Each wheel may have its own parameters (``params`` a list) or share one table.
    """

    def __init__(self, params: WheelParams | list[WheelParams], n: int | None = None,
                 rate_rad_s: float | np.ndarray = 0.0, dt_s: float = 1e-3) -> None:
        plist = params if isinstance(params, list) else [params] * (n or 1)
        self.params = plist
        self.n = len(plist)
        self.wp = np.stack([param_row(p) for p in plist])
        self.w = np.broadcast_to(np.asarray(rate_rad_s, float), (self.n,)).copy()
        self.y = np.array([initial_friction_nm(wi, p) for wi, p in zip(self.w, plist, strict=False)])
        self.t_s = 0.0
        self.dt_s = dt_s

    def run(self, duration_s: float, cmd_nm=0.0, amp_nm=0.0, gamma_rad_s=0.0, gamma_rate=0.0,
            t_ref_s=None, record_every_s: float | None = None) -> dict[str, np.ndarray]:
        """Integrate for ``duration_s`` with held command plus dither; return the record."""
        nsteps = int(round(duration_s / self.dt_s))
        if nsteps < 1:
            nsteps = 1
        b = lambda v: np.broadcast_to(np.asarray(v, float), (self.n,)).copy()  # noqa: E731
        t_ref = b(self.t_s if t_ref_s is None else t_ref_s)
        rec_every = 0 if record_every_s is None else max(1, int(round(record_every_s / self.dt_s)))
        nrec = nsteps // rec_every if rec_every else 0
        out_t = np.empty(nrec)
        out = {k: np.empty((nrec, self.n)) for k in ("w", "y", "tr", "tm")}
        K.run_wheels(self.w, self.y, self.t_s, self.dt_s, nsteps, b(cmd_nm), b(amp_nm), b(gamma_rad_s),
                     b(gamma_rate), t_ref, self.wp, rec_every, out_t, out["w"], out["y"], out["tr"], out["tm"])
        self.t_s += nsteps * self.dt_s
        return {"t_s": out_t, "rate_rad_s": out["w"], "friction_nm": out["y"],
                "reaction_torque_nm": out["tr"], "motor_torque_nm": out["tm"]}


class WheelModel:
    """One wheel for device emulators: ``advance(dt, setpoint)`` integrates with internal sub-steps.

    ``reaction_torque_nm`` is T_r = -J dw/dt at the end of the last advance (the torque sensor's
    truth), ``motor_torque_nm`` the torque the motor produced.
    """

    def __init__(self, params: WheelParams, rate_rad_s: float = 0.0, dt_s: float = 1e-3) -> None:
        self.params = params
        self._b = WheelBatch(params, 1, rate_rad_s, dt_s)
        self.reaction_torque_nm = 0.0
        self.motor_torque_nm = 0.0

    @property
    def t_s(self) -> float:
        return self._b.t_s

    @property
    def rate_rad_s(self) -> float:
        return float(self._b.w[0])

    @property
    def friction_nm(self) -> float:
        return float(self._b.y[0])

    def advance(self, duration_s: float, torque_nm: float, dither_amplitude_nm: float = 0.0,
                dither_freq_rad_s: float = 0.0, dither_t0_s: float = 0.0) -> None:
        rec = self._b.run(duration_s, torque_nm, dither_amplitude_nm, dither_freq_rad_s, 0.0,
                          dither_t0_s, record_every_s=duration_s)
        if rec["t_s"].size:
            self.reaction_torque_nm = float(rec["reaction_torque_nm"][-1, 0])
            self.motor_torque_nm = float(rec["motor_torque_nm"][-1, 0])
