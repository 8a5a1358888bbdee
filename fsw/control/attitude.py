"""Three-axis attitude controller: PID on the LVLH attitude error with gyroscopic feed-forward.

Pure step function (REQ ATT-001..004). Error: small-angle vector e = 2 vec(q_BL) (q_w >= 0).
Rate error: w_err = w - C_BL w_L, w_L = (0, 0, orbit_rate) (the LVLH frame's rate).
Body torque demand::

    tau = -Kp e - Kd w_err - Ki int(e) + w x (I w + h_w)        (gyroscopic term if enabled)

Gains from the stated closed-loop design per axis: Kp = I wn^2, Kd = 2 zeta wn I, Ki = Kp / Ti,
so each axis closes at natural frequency wn (``controller.bandwidth_rad_s``) with damping zeta.
The integrator is clamped so Ki*int(e) never exceeds the torque limit (anti-windup).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class AttitudeGains:
    kp: Vec3
    kd: Vec3
    ki: Vec3

    @staticmethod
    def from_bandwidth(inertia_kg_m2: Vec3, wn_rad_s: float, zeta: float, ti_s: float) -> "AttitudeGains":
        kp = tuple(i * wn_rad_s ** 2 for i in inertia_kg_m2)
        kd = tuple(2.0 * zeta * wn_rad_s * i for i in inertia_kg_m2)
        ki = tuple(k / ti_s for k in kp)
        return AttitudeGains(kp, kd, ki)  # type: ignore[arg-type]


class AttitudeState(NamedTuple):
    integral_rad_s: Vec3 = (0.0, 0.0, 0.0)


def attitude_error(q_bl) -> Vec3:
    """Small-angle attitude error (rad) of B relative to L from scalar-last q_BL."""
    s = 1.0 if q_bl[3] >= 0.0 else -1.0
    return (2.0 * s * q_bl[0], 2.0 * s * q_bl[1], 2.0 * s * q_bl[2])


def lvlh_rate_in_body(q_bl, orbit_rate_rad_s: float) -> Vec3:
    """C_BL (0, 0, w0): third column of C_BL."""
    qx, qy, qz, qw = q_bl
    return (orbit_rate_rad_s * 2.0 * (qx * qz - qw * qy),
            orbit_rate_rad_s * 2.0 * (qy * qz + qw * qx),
            orbit_rate_rad_s * (qw * qw - qx * qx - qy * qy + qz * qz))


def attitude_step(state: AttitudeState, q_bl, rate_rad_s: Vec3, h_wheels_nms: Vec3, dt_s: float,
                  gains: AttitudeGains, inertia_kg_m2: Vec3, orbit_rate_rad_s: float,
                  gyroscopic_ff: bool, torque_limit_nm: float) -> tuple[AttitudeState, Vec3, Vec3]:
    """One controller cycle -> (new state, body torque demand N-m, attitude error rad)."""
    e = attitude_error(q_bl)
    wl = lvlh_rate_in_body(q_bl, orbit_rate_rad_s)
    werr = tuple(rate_rad_s[i] - wl[i] for i in range(3))
    integ = []
    for i in range(3):
        v = state.integral_rad_s[i] + e[i] * dt_s
        if gains.ki[i] > 0.0:
            lim = torque_limit_nm / gains.ki[i]
            v = max(-lim, min(lim, v))
        integ.append(v)
    tau = [-gains.kp[i] * e[i] - gains.kd[i] * werr[i] - gains.ki[i] * integ[i] for i in range(3)]
    if gyroscopic_ff:
        w = rate_rad_s
        h = tuple(inertia_kg_m2[i] * w[i] + h_wheels_nms[i] for i in range(3))
        tau[0] += w[1] * h[2] - w[2] * h[1]
        tau[1] += w[2] * h[0] - w[0] * h[2]
        tau[2] += w[0] * h[1] - w[1] * h[0]
    return AttitudeState(tuple(integ)), (tau[0], tau[1], tau[2]), e  # type: ignore[return-value]


def allocate(torque_body_nm: Vec3) -> Vec3:
    """Wheel torque allocation for three wheels on the body axes (REQ ATT-004).

    The vehicle feels -dh_w/dt, so the motor torque that produces body torque tau is -tau.
    """
    return (-torque_body_nm[0], -torque_body_nm[1], -torque_body_nm[2])


def closed_loop_poles(wn_rad_s: float, zeta: float, ti_s: float) -> list[complex]:
    """Roots of s^3 + 2 zeta wn s^2 + wn^2 s + wn^2/Ti (one rigid axis with the PID above)."""
    import numpy as np
    return list(np.roots([1.0, 2 * zeta * wn_rad_s, wn_rad_s ** 2, wn_rad_s ** 2 / ti_s]))

