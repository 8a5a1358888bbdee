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
    """One controller cycle -> (new state, body torque demand N-m, attitude error rad); the
    arithmetic is ``attitude_core``'s (what the flight cycle runs)."""
    s = list(state.integral_rad_s)
    pa = attitude_params(dt_s, gains, inertia_kg_m2, orbit_rate_rad_s, gyroscopic_ff, torque_limit_nm)
    t0, t1, t2, e0, e1, e2 = attitude_core(s, 0, pa, 0, q_bl[0], q_bl[1], q_bl[2], q_bl[3], rate_rad_s[0],
                                           rate_rad_s[1], rate_rad_s[2], h_wheels_nms[0], h_wheels_nms[1],
                                           h_wheels_nms[2])
    return _tn(AttitudeState, ((s[0], s[1], s[2]),)), (t0, t1, t2), (e0, e1, e2)


# the attitude block of a flight instance's parameter list (``attitude_params``), at P[a + k]
AP_DT, AP_KP, AP_KD, AP_KI, AP_I, AP_W0, AP_GYRO, AP_LIMIT = 0, 1, 4, 7, 10, 13, 14, 15
N_AP = 16


def attitude_params(dt_s: float, gains: AttitudeGains, inertia_kg_m2: Vec3, orbit_rate_rad_s: float,
                    gyroscopic_ff: bool, torque_limit_nm: float) -> list:
    """The controller's constants as the numbers ``attitude_core`` reads."""
    return [dt_s, *gains.kp, *gains.kd, *gains.ki, *inertia_kg_m2, orbit_rate_rad_s, gyroscopic_ff, torque_limit_nm]


def attitude_core(S, k, P, a, qx, qy, qz, qw, wx, wy, wz, h0, h1, h2):
    """``attitude_step`` on plain numbers: the integrator at ``S[k:k + 3]`` (updated in place), the
    ``attitude_params`` block at ``P[a:]``; -> (body torque demand (3), attitude error (3)).
    Written in the subset of Python that numba compiles (the compiled populations run it)."""
    dt_s = P[a + AP_DT]
    s2 = 2.0 if qw >= 0.0 else -2.0
    e0, e1, e2 = s2 * qx, s2 * qy, s2 * qz                     # attitude_error(q_bl)
    w0 = P[a + AP_W0]                                          # lvlh_rate_in_body(q_bl, w0)
    we0 = wx - w0 * 2.0 * (qx * qz - qw * qy)
    we1 = wy - w0 * 2.0 * (qy * qz + qw * qx)
    we2 = wz - w0 * (qw * qw - qx * qx - qy * qy + qz * qz)
    kp0, kp1, kp2 = P[a + AP_KP], P[a + AP_KP + 1], P[a + AP_KP + 2]
    kd0, kd1, kd2 = P[a + AP_KD], P[a + AP_KD + 1], P[a + AP_KD + 2]
    ki0, ki1, ki2 = P[a + AP_KI], P[a + AP_KI + 1], P[a + AP_KI + 2]
    torque_limit_nm = P[a + AP_LIMIT]
    i0, i1, i2 = S[k] + e0 * dt_s, S[k + 1] + e1 * dt_s, S[k + 2] + e2 * dt_s
    # anti-windup: Ki * integral never exceeds the torque limit
    if ki0 > 0.0:
        lim = torque_limit_nm / ki0
        i0 = -lim if i0 < -lim else (lim if i0 > lim else i0)
    if ki1 > 0.0:
        lim = torque_limit_nm / ki1
        i1 = -lim if i1 < -lim else (lim if i1 > lim else i1)
    if ki2 > 0.0:
        lim = torque_limit_nm / ki2
        i2 = -lim if i2 < -lim else (lim if i2 > lim else i2)
    t0 = -kp0 * e0 - kd0 * we0 - ki0 * i0
    t1 = -kp1 * e1 - kd1 * we1 - ki1 * i1
    t2 = -kp2 * e2 - kd2 * we2 - ki2 * i2
    if P[a + AP_GYRO]:
        hx = P[a + AP_I] * wx + h0
        hy = P[a + AP_I + 1] * wy + h1
        hz = P[a + AP_I + 2] * wz + h2
        t0 += wy * hz - wz * hy
        t1 += wz * hx - wx * hz
        t2 += wx * hy - wy * hx
    S[k] = i0
    S[k + 1] = i1
    S[k + 2] = i2
    return t0, t1, t2, e0, e1, e2


def allocate(torque_body_nm: Vec3) -> Vec3:
    """Wheel torque allocation for three wheels on the body axes (REQ ATT-004).

    The vehicle feels -dh_w/dt, so the motor torque that produces body torque tau is -tau.
    """
    return (-torque_body_nm[0], -torque_body_nm[1], -torque_body_nm[2])


def closed_loop_poles(wn_rad_s: float, zeta: float, ti_s: float) -> list[complex]:
    """Roots of s^3 + 2 zeta wn s^2 + wn^2 s + wn^2/Ti (one rigid axis with the PID above)."""
    import numpy as np
    return list(np.roots([1.0, 2 * zeta * wn_rad_s, wn_rad_s ** 2, wn_rad_s ** 2 / ti_s]))

