"""Compiled plant kernels (numba): Dahl-friction wheels and the flexible spacecraft.

All kernels are batched: they step N independent wheels or vehicles held in arrays, so sweeps
and Monte Carlo run in one call. Integration is classical fixed-step RK4 with the drive command
held constant over a call (zero-order hold) and the electronics dither evaluated continuously at
every RK stage. See docs/physics.md for the equations and the step-size convergence evidence.

Wheel parameter rows (``wp[i, :]``): J, D, beta1, beta2, k (tanh scale: tanh(k*w)), motor torque
limit, speed limit, friction model code, coulomb smoothing rate.

Step size: the ``coulomb`` model's ``beta2 tanh(w / w_s)`` is a stiff spring in rate near zero,
``d(dw/dt)/dw = -(beta2 / w_s + D) / J`` (-3.3e3 1/s for Table 1 and w_s = 1e-4 rad/s; RK4 is
stable only for ``h |lambda| < 2.785``). The kernels therefore split each requested step of a
coulomb wheel into the fewest equal sub-steps with ``h |lambda| <= COULOMB_H_LAMBDA``
(:func:`substeps`); the Dahl models keep the requested step (one sub-step).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# friction model codes
DAHL = 0
DAHL_LITERAL = 1
COULOMB = 2

WP_J, WP_D, WP_B1, WP_B2, WP_K, WP_TMAX, WP_WMAX, WP_MODEL, WP_CSMOOTH = range(9)
N_WP = 9

#: RK4 sub-step bound for the coulomb model, h |lambda| at the stiff rate near zero (docs/physics.md:
#: the zero-crossing times converge to 0.1 % at this value; RK4 is unstable above 2.785)
COULOMB_H_LAMBDA = 0.5

# vehicle state layout
QX, QY, QZ, QW, WX, WY, WZ, ETA, ETAD, RW0, RW1, RW2, FY0, FY1, FY2 = range(15)
N_VS = 15
# vehicle parameter layout: I(3), delta(3), Omega, zeta, w0, gg, Minv(16)
VP_I, VP_DELTA, VP_OM, VP_ZETA, VP_W0, VP_GG, VP_MINV = 0, 3, 6, 7, 8, 9, 10
N_VP = 26


@njit(cache=True, inline="always")
def motor_torque(cmd, dither, w, wp):
    """Drive electronics: setpoint + dither, clamped to the motor limit, no torque past max speed."""
    tm = cmd + dither
    tmax = wp[WP_TMAX]
    if tm > tmax:
        tm = tmax
    elif tm < -tmax:
        tm = -tmax
    if abs(w) >= wp[WP_WMAX] and tm * w > 0.0:
        tm = 0.0
    return tm


@njit(cache=True, inline="always")
def friction_rate(w, y, wp):
    """dy/dt of the solid friction torque y (N-m/s); for COULOMB, y is algebraic (returns 0)."""
    model = int(wp[WP_MODEL])
    if model == COULOMB:
        return 0.0
    u = wp[WP_B2] - y * math.tanh(wp[WP_K] * w)
    if model == DAHL_LITERAL:
        return wp[WP_B1] * w * u * u
    return wp[WP_B1] * w * u * abs(u)


@njit(cache=True, inline="always")
def friction_torque(w, y, wp):
    """The solid friction torque acting on the rotor, opposing motion (N-m)."""
    if int(wp[WP_MODEL]) == COULOMB:
        return wp[WP_B2] * math.tanh(w / wp[WP_CSMOOTH])
    return y


@njit(cache=True)
def substeps(dt_s, wp):
    """Sub-steps of one ``dt_s`` step for a wheel row: 1 for the Dahl models; for coulomb the
    fewest with ``h (beta2 / w_s + D) / J <= COULOMB_H_LAMBDA`` (the stiff rate near zero)."""
    if int(wp[WP_MODEL]) != COULOMB:
        return 1
    lam = (wp[WP_B2] / wp[WP_CSMOOTH] + wp[WP_D]) / wp[WP_J]
    return max(1, int(math.ceil(dt_s * lam / COULOMB_H_LAMBDA - 1e-9)))


@njit(cache=True, inline="always")
def wheel_accel(w, y, tm, wp):
    """J dw/dt = T_m - y - D w (our sign convention; the paper's T_a is -T_m)."""
    return (tm - friction_torque(w, y, wp) - wp[WP_D] * w) / wp[WP_J]


@njit(cache=True)
def run_wheels(w, y, t0_s, dt_s, nsteps, cmd, amp, gamma0, gamma_rate, t_ref, wp, rec_every,
               out_t, out_w, out_y, out_tr, out_tm):
    """Step N isolated wheels (on a fixed base) for ``nsteps`` RK4 steps, in place (a coulomb
    wheel's steps split into :func:`substeps`).

    Applied torque: cmd[i] + amp[i]*sin(phase_i(t)), phase = g0*s + 0.5*grate*s^2, s = t - t_ref[i]
    (a fixed-frequency dither when grate = 0; a linear sweep otherwise).
    Every ``rec_every`` steps, one record row is written: time, rate, friction, reaction torque
    T_r = -J dw/dt, motor torque. Returns the number of rows written.
    """
    n = w.shape[0]
    nrec = 0
    maxrec = out_t.shape[0]
    msub = np.empty(n, np.int64)
    for i in range(n):
        msub[i] = substeps(dt_s, wp[i])
    for k in range(nsteps):
        t = t0_s + k * dt_s
        for i in range(n):
            p = wp[i]
            m = msub[i]
            h = dt_s / m
            for j in range(m):
                wi = w[i]
                yi = y[i]
                # RK4 with the dither evaluated at each stage time
                d1 = 0.0
                d2 = 0.0
                d3 = 0.0
                if amp[i] != 0.0:
                    s1 = t + j * h - t_ref[i]
                    s2 = s1 + 0.5 * h
                    s3 = s1 + h
                    d1 = amp[i] * math.sin(gamma0[i] * s1 + 0.5 * gamma_rate[i] * s1 * s1)
                    d2 = amp[i] * math.sin(gamma0[i] * s2 + 0.5 * gamma_rate[i] * s2 * s2)
                    d3 = amp[i] * math.sin(gamma0[i] * s3 + 0.5 * gamma_rate[i] * s3 * s3)
                tm1 = motor_torque(cmd[i], d1, wi, p)
                a1 = wheel_accel(wi, yi, tm1, p)
                b1 = friction_rate(wi, yi, p)
                w2 = wi + 0.5 * h * a1
                y2 = yi + 0.5 * h * b1
                tm2 = motor_torque(cmd[i], d2, w2, p)
                a2 = wheel_accel(w2, y2, tm2, p)
                b2 = friction_rate(w2, y2, p)
                w3 = wi + 0.5 * h * a2
                y3 = yi + 0.5 * h * b2
                tm3 = motor_torque(cmd[i], d2, w3, p)
                a3 = wheel_accel(w3, y3, tm3, p)
                b3 = friction_rate(w3, y3, p)
                w4 = wi + h * a3
                y4 = yi + h * b3
                tm4 = motor_torque(cmd[i], d3, w4, p)
                a4 = wheel_accel(w4, y4, tm4, p)
                b4 = friction_rate(w4, y4, p)
                w[i] = wi + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                y[i] = yi + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                if int(p[WP_MODEL]) == COULOMB:
                    y[i] = friction_torque(w[i], 0.0, p)
        if rec_every > 0 and (k + 1) % rec_every == 0 and nrec < maxrec:
            tn = t + dt_s
            out_t[nrec] = tn
            for i in range(n):
                p = wp[i]
                s = tn - t_ref[i]
                d = amp[i] * math.sin(gamma0[i] * s + 0.5 * gamma_rate[i] * s * s)
                tm = motor_torque(cmd[i], d, w[i], p)
                out_w[nrec, i] = w[i]
                out_y[nrec, i] = friction_torque(w[i], y[i], p)
                out_tr[nrec, i] = -p[WP_J] * wheel_accel(w[i], y[i], tm, p)
                out_tm[nrec, i] = tm
            nrec += 1
    return nrec


@njit(cache=True)
def _vehicle_deriv(x, t, u, vp, wp, dx):
    """State derivative of one flexible vehicle with three body-axis wheels; fills dx.

    u (12,): the held inputs, motor setpoints (3), electronics dither amplitude (3), frequency (3)
    and phase reference time (3), in one array (fewer arguments: this is called 4x per step).
    """
    qx, qy, qz, qw = x[QX], x[QY], x[QZ], x[QW]
    wx, wy, wz = x[WX], x[WY], x[WZ]
    eta, etad = x[ETA], x[ETAD]
    w0 = vp[VP_W0]
    # C_BL from q (scalar last, C = (s^2 - v.v) I + 2 v v^T - 2 s [v x]); third column = C_BL * z_L
    c13 = 2.0 * (qx * qz - qw * qy)
    c23 = 2.0 * (qy * qz + qw * qx)
    c33 = qw * qw - qx * qx - qy * qy + qz * qz
    # body rate relative to LVLH
    rx = wx - w0 * c13
    ry = wy - w0 * c23
    rz = wz - w0 * c33
    dx[QX] = 0.5 * (-(ry * qz - rz * qy) + qw * rx)
    dx[QY] = 0.5 * (-(rz * qx - rx * qz) + qw * ry)
    dx[QZ] = 0.5 * (-(rx * qy - ry * qx) + qw * rz)
    dx[QW] = -0.5 * (rx * qx + ry * qy + rz * qz)
    # wheels
    hd0 = 0.0
    hd1 = 0.0
    hd2 = 0.0
    for j in range(3):
        p = wp[j]
        wj = x[RW0 + j]
        yj = x[FY0 + j]
        d = 0.0
        if u[3 + j] != 0.0:
            d = u[3 + j] * math.sin(u[6 + j] * (t - u[9 + j]))
        tm = motor_torque(u[j], d, wj, p)
        acc = wheel_accel(wj, yj, tm, p)
        dx[RW0 + j] = acc
        dx[FY0 + j] = friction_rate(wj, yj, p)
        hdj = p[WP_J] * acc
        if j == 0:
            hd0 = hdj
        elif j == 1:
            hd1 = hdj
        else:
            hd2 = hdj
    ix, iy, iz = vp[VP_I], vp[VP_I + 1], vp[VP_I + 2]
    dlx, dly, dlz = vp[VP_DELTA], vp[VP_DELTA + 1], vp[VP_DELTA + 2]
    hx = ix * wx + dlx * etad + wp[0, WP_J] * x[RW0]
    hy = iy * wy + dly * etad + wp[1, WP_J] * x[RW1]
    hz = iz * wz + dlz * etad + wp[2, WP_J] * x[RW2]
    tex = 0.0
    tey = 0.0
    tez = 0.0
    if vp[VP_GG] != 0.0:
        # nadir unit vector in body = C_BL * x_L (first column)
        nx = qw * qw + qx * qx - qy * qy - qz * qz
        ny = 2.0 * (qx * qy - qw * qz)
        nz = 2.0 * (qx * qz + qw * qy)
        k3 = 3.0 * w0 * w0
        tex = k3 * (ny * iz * nz - nz * iy * ny)
        tey = k3 * (nz * ix * nx - nx * iz * nz)
        tez = k3 * (nx * iy * ny - ny * ix * nx)
    r0 = tex - hd0 - (wy * hz - wz * hy)
    r1 = tey - hd1 - (wz * hx - wx * hz)
    r2 = tez - hd2 - (wx * hy - wy * hx)
    om = vp[VP_OM]
    r3 = -2.0 * vp[VP_ZETA] * om * etad - om * om * eta
    m = VP_MINV
    dx[WX] = vp[m + 0] * r0 + vp[m + 1] * r1 + vp[m + 2] * r2 + vp[m + 3] * r3
    dx[WY] = vp[m + 4] * r0 + vp[m + 5] * r1 + vp[m + 6] * r2 + vp[m + 7] * r3
    dx[WZ] = vp[m + 8] * r0 + vp[m + 9] * r1 + vp[m + 10] * r2 + vp[m + 11] * r3
    dx[ETAD] = vp[m + 12] * r0 + vp[m + 13] * r1 + vp[m + 14] * r2 + vp[m + 15] * r3
    dx[ETA] = etad


@njit(cache=True)
def run_vehicles(x, t0_s, dt_s, nsteps, u_in, vp, wp, stats):
    """Advance N vehicles ``nsteps`` RK4 steps with held commands; in place (each step split into
    the :func:`substeps` of the vehicle's stiffest wheel: 1 unless a wheel uses the coulomb model).

    x: (N, 15) state; u_in: (N, 4, 3) held inputs: motor setpoints, electronics dither amplitude,
    frequency and phase reference time; vp: (N, 26); wp: (N, 3, 9).
    stats (N, 12) receives, over the interval: mean wheel rate (3), max |attitude error| per axis
    (3, small-angle 2*q_vec, sampled at the steps), mean reaction torque (3), and the reaction
    torque at the end (3). The means do not depend on the step beyond the state's own error: the
    mean reaction torque is exactly -J (w_end - w_start) / T (T_r = -J dw/dt), and the mean rate
    is the trapezoid rule with its end correction h^2/12 (w'(t0) - w'(tN)) (Euler-Maclaurin; the
    same order as RK4's cubic dense output).
    """
    n = x.shape[0]
    k1 = np.empty(N_VS)
    k2 = np.empty(N_VS)
    k3 = np.empty(N_VS)
    k4 = np.empty(N_VS)
    xs = np.empty(N_VS)
    u = np.empty(12)
    w_start = np.empty(3)
    a_start = np.empty(3)
    for i in range(n):
        xi = x[i]
        vpi, wpi = vp[i], wp[i]
        for r in range(4):
            for j in range(3):
                u[3 * r + j] = u_in[i, r, j]
        for j in range(12):
            stats[i, j] = 0.0
        for j in range(3):
            w_start[j] = xi[RW0 + j]
        m = 1
        for j in range(3):
            m = max(m, substeps(dt_s, wpi[j]))
        h = dt_s / m
        for k in range(nsteps * m):
            t = t0_s + k * h
            _vehicle_deriv(xi, t, u, vpi, wpi, k1)
            if k == 0:
                for j in range(3):
                    a_start[j] = k1[RW0 + j]
            for j in range(3):
                stats[i, j] += 0.5 * xi[RW0 + j]
            for j in range(N_VS):
                xs[j] = xi[j] + 0.5 * h * k1[j]
            _vehicle_deriv(xs, t + 0.5 * h, u, vpi, wpi, k2)
            for j in range(N_VS):
                xs[j] = xi[j] + 0.5 * h * k2[j]
            _vehicle_deriv(xs, t + 0.5 * h, u, vpi, wpi, k3)
            for j in range(N_VS):
                xs[j] = xi[j] + h * k3[j]
            _vehicle_deriv(xs, t + h, u, vpi, wpi, k4)
            for j in range(N_VS):
                xi[j] = xi[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            for j in range(3):
                if int(wp[i, j, WP_MODEL]) == COULOMB:
                    xi[FY0 + j] = friction_torque(xi[RW0 + j], 0.0, wp[i, j])
            qn = math.sqrt(xi[QX] ** 2 + xi[QY] ** 2 + xi[QZ] ** 2 + xi[QW] ** 2)
            for j in range(4):
                xi[j] /= qn
            sgn = 1.0 if xi[QW] >= 0.0 else -1.0
            for j in range(3):
                stats[i, j] += 0.5 * xi[RW0 + j]
                e = abs(2.0 * sgn * xi[QX + j])
                if e > stats[i, 3 + j]:
                    stats[i, 3 + j] = e
        _vehicle_deriv(xi, t0_s + nsteps * dt_s, u, vpi, wpi, k1)
        span = nsteps * dt_s
        for j in range(3):
            stats[i, j] = (stats[i, j] * h + h * h / 12.0 * (a_start[j] - k1[RW0 + j])) / span
            stats[i, 6 + j] = -wp[i, j, WP_J] * (xi[RW0 + j] - w_start[j]) / span
            stats[i, 9 + j] = -wpi[j, WP_J] * k1[RW0 + j]
