"""Flexible spacecraft with three body-axis reaction wheels, Earth-pointing in a circular orbit.

Frames: LVLH L (x toward Earth = yaw, y aft = roll, z along the positive orbit normal = pitch),
rotating at +orbit_rate about z_L relative to inertial space; body B, attitude ``q_BL`` (scalar
last). Hybrid-coordinate (Likins) equations with one array mode eta::

    I w_dot + delta eta_ddot = T_ext - h_w_dot - w x H,    H = I w + delta eta_dot + h_w
    eta_ddot + 2 zeta Om eta_dot + Om^2 eta + delta . w_dot = 0
    J dW_i/dt = T_m,i - y_i - D W_i     (each wheel; h_w,i = J W_i, W relative to the body)

I (Table 2) includes the wheels' inertia; the wheels' momentum is their rate relative to the body,
so total momentum H is exactly conserved without external torque. ``Om`` is the cantilever
(fixed-base) frequency; with ``mode_frequency_basis: free`` it is chosen so the coupled free
vehicle oscillates at ``mode_frequency_rad_s``: Om = f * sqrt(1 - delta^T I^-1 delta).
"""
from __future__ import annotations

import math

import numpy as np
from rwdither.fsw.config import RPM, Config, VehicleParams
from rwdither.sim import kernels as K
from rwdither.sim.wheel import initial_friction_nm, param_row


def coupling_fraction(v: VehicleParams) -> float:
    """delta^T I^-1 delta: the share of the mode's modal mass carried by rigid rotation."""
    return float(sum(d * d / i for d, i in zip(v.mode_coupling_sqrt_kg_m2, v.inertia_kg_m2, strict=False)))


def cantilever_frequency_rad_s(v: VehicleParams) -> float:
    """The Om of the modal equation for the configured frequency and basis."""
    if v.mode_frequency_basis == "fixed_base":
        return v.mode_frequency_rad_s
    return v.mode_frequency_rad_s * math.sqrt(1.0 - coupling_fraction(v))


def free_frequency_rad_s(v: VehicleParams) -> float:
    """Frequency of the free (unconstrained) vehicle's flexible mode."""
    return cantilever_frequency_rad_s(v) / math.sqrt(1.0 - coupling_fraction(v))


def vehicle_param_row(v: VehicleParams) -> np.ndarray:
    row = np.zeros(K.N_VP)
    row[K.VP_I:K.VP_I + 3] = v.inertia_kg_m2
    row[K.VP_DELTA:K.VP_DELTA + 3] = v.mode_coupling_sqrt_kg_m2
    row[K.VP_OM] = cantilever_frequency_rad_s(v)
    row[K.VP_ZETA] = v.mode_damping
    row[K.VP_W0] = v.orbit_rate_rad_s
    row[K.VP_GG] = 1.0 if v.gravity_gradient else 0.0
    m = np.zeros((4, 4))
    m[:3, :3] = np.diag(v.inertia_kg_m2)
    m[:3, 3] = v.mode_coupling_sqrt_kg_m2
    m[3, :3] = v.mode_coupling_sqrt_kg_m2
    m[3, 3] = 1.0
    row[K.VP_MINV:K.VP_MINV + 16] = np.linalg.inv(m).ravel()
    return row


def small_angle_quaternion(theta_rad) -> np.ndarray:
    """Scalar-last quaternion for a rotation vector theta (exact axis-angle)."""
    th = np.asarray(theta_rad, float)
    return np.array(small_angle_q(float(th[0]), float(th[1]), float(th[2])))


def small_angle_q(t0: float, t1: float, t2: float) -> tuple[float, float, float, float]:
    """``small_angle_quaternion`` on three numbers (the simulated attitude sensor of a compiled
    population runs it: plain arithmetic, no BLAS call, so both paths give the same bits)."""
    a = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if a < 1e-300:
        return 0.0, 0.0, 0.0, 1.0
    s = math.sin(a / 2)
    return t0 / a * s, t1 / a * s, t2 / a * s, math.cos(a / 2)


def dcm_bl(q) -> np.ndarray:
    """C_BL from scalar-last q: (s^2 - v.v) I + 2 v v^T - 2 s [v x]."""
    v = np.asarray(q[:3], float)
    s = float(q[3])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return (s * s - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) - 2.0 * s * vx


def drift_rates(configs: list[Config]) -> np.ndarray | None:
    """(N, 3): per vehicle the relative rates of change of beta2 and D [1/s] and the time they start
    from (scenario.t0_s), from ``wheel.beta2_drift`` / ``viscous_drift`` (fractions over the run);
    None when no vehicle's wheel drifts (the constant-friction plant)."""
    if not any(c.wheel.beta2_drift or c.wheel.viscous_drift for c in configs):
        return None
    return np.array([[c.wheel.beta2_drift / c.scenario.duration_s, c.wheel.viscous_drift / c.scenario.duration_s,
                      c.scenario.t0_s] for c in configs])


class VehiclePlant:
    """N independent copies of the spacecraft (batched), each with its own config if given a list."""

    def __init__(self, configs: Config | list[Config], n: int | None = None) -> None:
        cl = configs if isinstance(configs, list) else [configs] * (n or 1)
        self.configs = cl
        self.n = len(cl)
        self.dt_s = cl[0].plant.dt_s
        for c in cl:
            if c.plant.dt_s != self.dt_s:
                raise ValueError("plant.dt_s must be the same for every vehicle in a batch")
        self.vp = np.stack([vehicle_param_row(c.vehicle) for c in cl])
        self.wp = np.stack([np.stack([param_row(c.wheel)] * 3) for c in cl])
        self.x = np.zeros((self.n, K.N_VS))
        for i, c in enumerate(cl):
            s = c.scenario
            self.x[i, K.QX:K.QW + 1] = small_angle_quaternion(s.initial_attitude_error_rad)
            c_bl = dcm_bl(self.x[i, :4])
            self.x[i, K.WX:K.WZ + 1] = c_bl @ np.array([0.0, 0.0, c.vehicle.orbit_rate_rad_s]) \
                + np.asarray(s.initial_rate_error_rad_s)
            for j in range(3):
                w = s.wheel_speed_rpm[j] * RPM
                self.x[i, K.RW0 + j] = w
                self.x[i, K.FY0 + j] = initial_friction_nm(w, c.wheel)
        self.t_s = cl[0].scenario.t0_s
        self.stats = np.zeros((self.n, 12))
        # ageing friction (wheel.beta2_drift, wheel.viscous_drift): linear in time over the run
        self.drift = drift_rates(cl)
        self._drift_factor = np.ones((self.n, 2))

    # --- truth accessors -------------------------------------------------------------------
    @property
    def q_bl(self) -> np.ndarray:
        return self.x[:, K.QX:K.QW + 1]

    @property
    def body_rate_rad_s(self) -> np.ndarray:
        return self.x[:, K.WX:K.WZ + 1]

    @property
    def wheel_rate_rad_s(self) -> np.ndarray:
        return self.x[:, K.RW0:K.RW2 + 1]

    @property
    def friction_nm(self) -> np.ndarray:
        return self.x[:, K.FY0:K.FY2 + 1]

    @property
    def modal(self) -> np.ndarray:
        return self.x[:, K.ETA]

    def attitude_error_rad(self) -> np.ndarray:
        """Small-angle attitude error of B relative to L, (N, 3): 2 * vec(q) with q_w >= 0."""
        sgn = np.where(self.x[:, K.QW] >= 0, 1.0, -1.0)
        return 2.0 * sgn[:, None] * self.x[:, K.QX:K.QZ + 1]

    def momentum_inertial(self) -> np.ndarray:
        """Total angular momentum in inertial axes (N, 3); constant without external torque."""
        out = np.zeros((self.n, 3))
        for i in range(self.n):
            v = self.vp[i]
            h_b = v[K.VP_I:K.VP_I + 3] * self.x[i, K.WX:K.WZ + 1] \
                + v[K.VP_DELTA:K.VP_DELTA + 3] * self.x[i, K.ETAD] \
                + self.wp[i, :, K.WP_J] * self.x[i, K.RW0:K.RW2 + 1]
            c_bl = dcm_bl(self.x[i, :4])
            a = v[K.VP_W0] * self.t_s   # L relative to inertial: rotation by +a about z
            c_il = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
            out[i] = c_il @ c_bl.T @ h_b
        return out

    # --- stepping ----------------------------------------------------------------------------
    def advance(self, duration_s: float, motor_cmd_nm, dither_amp_nm=None, dither_freq_rad_s=None,
                dither_t0_s=None) -> np.ndarray:
        """Integrate ``duration_s`` with held motor setpoints (N, 3) and electronics dither.

        The interval is split into the fewest equal RK4 steps no longer than ``plant.dt_s``, so any
        control rate works (5 Hz and 20 ms: 10 steps of 20 ms; 3 Hz: 17 steps of 19.6 ms).

        Returns the interval statistics (N, 12): mean wheel rate (3), max |attitude error| (3),
        mean reaction torque (3), reaction torque at the end (3).
        """
        nsteps, h_s = self.steps_for(duration_s)
        u = np.zeros((self.n, 4, 3))
        for r, v in enumerate((motor_cmd_nm, dither_amp_nm, dither_freq_rad_s, dither_t0_s)):
            if v is not None:
                u[:, r, :] = np.broadcast_to(np.asarray(v, float), (self.n, 3))
        return self.run_steps(nsteps, h_s, u)

    def steps_for(self, duration_s: float) -> tuple[int, float]:
        """RK4 steps for an interval: the fewest equal steps no longer than ``plant.dt_s``."""
        if not duration_s > 0.0:
            raise ValueError(f"duration {duration_s} s must be > 0")
        nsteps = max(1, math.ceil(duration_s / self.dt_s - 1e-9))
        return nsteps, duration_s / nsteps

    def friction_factors(self, t_s: float) -> np.ndarray:
        """(N, 2): beta2 and D of each vehicle's wheels at ``t_s`` over their configured values."""
        if self.drift is None:
            return np.ones((self.n, 2))
        return 1.0 + self.drift[:, :2] * (t_s - self.drift[:, 2:3])

    def run_steps(self, nsteps: int, h_s: float, u: np.ndarray) -> np.ndarray:
        """``advance`` without argument conversion: ``u`` is the C-contiguous float (N, 4, 3) input
        array (motor setpoints, dither amplitude, frequency, phase reference time).

        Ageing wheels (``drift_rates``) have their beta2 and D set, before the interval, to their
        values at its midpoint (piecewise constant over one control period: at the drift set's
        +-30 % over 1,500 s a period changes them by 4e-5 of their value); without drift nothing
        changes and the step is the constant-friction one, bit for bit."""
        if self.drift is not None:
            f = self.friction_factors(self.t_s + 0.5 * nsteps * h_s)
            ratio = f / self._drift_factor          # relative: a wheel made frictionless stays so
            self.wp[:, :, K.WP_B2] *= ratio[:, 0:1]
            self.wp[:, :, K.WP_D] *= ratio[:, 1:2]
            self._drift_factor = f
        K.run_vehicles(self.x, self.t_s, h_s, nsteps, u, self.vp, self.wp, self.stats)
        self.t_s += nsteps * h_s
        return self.stats
