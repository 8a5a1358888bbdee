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
from typing import Any, NamedTuple

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class AttitudeGains:
    kp: Vec3
    kd: Vec3
    ki: Vec3

    @staticmethod
    def from_bandwidth(inertia_kg_m2: Vec3, wn_rad_s: float, zeta: float, ti_s: float) -> AttitudeGains:
        kp = tuple(i * wn_rad_s ** 2 for i in inertia_kg_m2)
        kd = tuple(2.0 * zeta * wn_rad_s * i for i in inertia_kg_m2)
        ki = tuple(k / ti_s for k in kp)
        return AttitudeGains(kp, kd, ki)  # type: ignore[arg-type]


# The per-cycle NamedTuples built in C (``tuple.__new__`` with every field), not by the generated
# ``__new__``, a Python-level call that costs more than the arithmetic around it.
_tn: Any = tuple.__new__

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
    qx, qy, qz, qw = q_bl
    s2 = 2.0 if qw >= 0.0 else -2.0
    e0, e1, e2 = s2 * qx, s2 * qy, s2 * qz                     # attitude_error(q_bl)
    w0 = orbit_rate_rad_s                                      # lvlh_rate_in_body(q_bl, w0)
    wx, wy, wz = rate_rad_s
    we0 = wx - w0 * 2.0 * (qx * qz - qw * qy)
    we1 = wy - w0 * 2.0 * (qy * qz + qw * qx)
    we2 = wz - w0 * (qw * qw - qx * qx - qy * qy + qz * qz)
    kp, kd, ki = gains.kp, gains.kd, gains.ki
    i0, i1, i2 = state.integral_rad_s
    i0, i1, i2 = i0 + e0 * dt_s, i1 + e1 * dt_s, i2 + e2 * dt_s
    # anti-windup: Ki * integral never exceeds the torque limit
    if ki[0] > 0.0:
        lim = torque_limit_nm / ki[0]
        i0 = -lim if i0 < -lim else (lim if i0 > lim else i0)
    if ki[1] > 0.0:
        lim = torque_limit_nm / ki[1]
        i1 = -lim if i1 < -lim else (lim if i1 > lim else i1)
    if ki[2] > 0.0:
        lim = torque_limit_nm / ki[2]
        i2 = -lim if i2 < -lim else (lim if i2 > lim else i2)
    t0 = -kp[0] * e0 - kd[0] * we0 - ki[0] * i0
    t1 = -kp[1] * e1 - kd[1] * we1 - ki[1] * i1
    t2 = -kp[2] * e2 - kd[2] * we2 - ki[2] * i2
    if gyroscopic_ff:
        hx = inertia_kg_m2[0] * wx + h_wheels_nms[0]
        hy = inertia_kg_m2[1] * wy + h_wheels_nms[1]
        hz = inertia_kg_m2[2] * wz + h_wheels_nms[2]
        t0 += wy * hz - wz * hy
        t1 += wz * hx - wx * hz
        t2 += wx * hy - wy * hx
    return _tn(AttitudeState, ((i0, i1, i2),)), (t0, t1, t2), (e0, e1, e2)


def allocate(torque_body_nm: Vec3) -> Vec3:
    """Wheel torque allocation for three wheels on the body axes (REQ ATT-004).

    The vehicle feels -dh_w/dt, so the motor torque that produces body torque tau is -tau.
    """
    return (-torque_body_nm[0], -torque_body_nm[1], -torque_body_nm[2])


def closed_loop_poles(wn_rad_s: float, zeta: float, ti_s: float) -> list[complex]:
    """Roots of s^3 + 2 zeta wn s^2 + wn^2 s + wn^2/Ti (one rigid axis with the PID above)."""
    import numpy as np
    return list(np.roots([1.0, 2 * zeta * wn_rad_s, wn_rad_s ** 2, wn_rad_s ** 2 / ti_s]))

