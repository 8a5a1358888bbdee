"""Validation of the wheel plant (sim/wheel.py, sim/kernels.py) against closed-form results.

Every check compares the compiled RK4 kernel with an analytic solution of the same equations
(paper Eq. 3, in the sign-preserving Dahl form, Eq. 7 for the linearization) or with itself
(step halving, batch against single runs). Tolerances are stated next to each assertion.

Conventions: J dw/dt = T_m - y - D w; dy/dt = beta1 w u|u|, u = beta2 - y tanh(k w).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from rwdither.fsw import config
from rwdither.sim import kernels as K
from rwdither.sim.wheel import WheelBatch, WheelModel, eigenvalues, equilibrium_friction_nm, param_row, rk4_substeps

P = config.load().wheel                     # Table 1 wheel with the shipped alpha / rate unit
J, D, B1, B2, KS = (P.inertia_kg_m2, P.viscous_nm_s_rad, P.beta1_per_nm_rad, P.beta2_nm,
                    P.signum_scale)
SIGMA = B1 * B2 ** 2                        # pre-sliding stiffness, 2.39 N-m/rad
OMEGA_D = math.sqrt(SIGMA / J - (D / (2 * J)) ** 2)   # damped rest frequency, 7.456 rad/s
DECAY = D / (2 * J)                         # linear envelope decay rate, 0.1047 1/s


def wheel(**changes) -> config.WheelParams:
    return dataclasses.replace(P, **changes)


def zero_crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Times of sign changes of x, linearly interpolated between samples."""
    idx = np.nonzero(np.signbit(x[:-1]) != np.signbit(x[1:]))[0]
    return t[idx] - x[idx] * (t[idx + 1] - t[idx]) / (x[idx + 1] - x[idx])


# --------------------------------------------------------------------------------------------
# Eq. 7: the linearization at rest
# --------------------------------------------------------------------------------------------

def test_WHL_001_eigenvalues_eq7_match_paper():
    """Table 1 into Eq. 7 gives -0.1 +/- j7.45 rad/s (paper, tolerance 0.01 rad/s)."""
    lam = eigenvalues(P)
    lam = lam[np.argsort(lam.imag)]
    assert lam[1].real == pytest.approx(-0.1, abs=0.01)
    assert lam[1].imag == pytest.approx(7.45, abs=0.01)
    assert lam[0] == pytest.approx(np.conj(lam[1]), abs=1e-12)
    # and the closed form of Eq. 7 itself
    assert lam[1].real == pytest.approx(-DECAY, rel=1e-12)
    assert lam[1].imag == pytest.approx(OMEGA_D, rel=1e-12)


def test_WHL_001_rest_frequency_property_matches_eq7():
    assert P.rest_stiffness_nm_rad == pytest.approx(2.3912, abs=1e-4)
    assert P.rest_frequency_rad_s == pytest.approx(math.sqrt(SIGMA / J), rel=1e-12)


# --------------------------------------------------------------------------------------------
# Sliding equilibrium at constant rate
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kw", [40.0, -40.0, 0.4, -0.4, 1.7])
def test_WHL_002_sliding_friction_follows_exact_solution_at_constant_rate(kw):
    """With the rate held (J = 1e15 kg-m^2), y(t) from 0 has the closed form
    u(t) = beta2 / (1 + c beta2 t), c = beta1 w tanh(k w), y = (beta2 - u) / tanh(k w);
    it tends to beta2 / tanh(k w) (-> beta2 sign(w) well above the smoothing width 1/k).
    Rates are set as multiples of 1/k so the test holds for any alpha and rate unit."""
    rate_rad_s = kw / KS
    th = math.tanh(kw)
    c = B1 * rate_rad_s * th
    rel_time = 1.0 / (c * B2)                             # time for u to halve
    dt = min(1e-3, 0.02 * rel_time)
    b = WheelBatch(wheel(inertia_kg_m2=1e15), 1, rate_rad_s, dt_s=dt)
    b.y[:] = 0.0                                          # unstrained bearing at t = 0
    rec = b.run(100.0 * rel_time, record_every_s=0.05 * rel_time)
    u = B2 / (1.0 + c * B2 * rec["t_s"])
    y_exact = (B2 - u) / th
    # the rate is held to 1e-9 relative, so the closed form applies; RK4 at 1/50 of the relaxation
    # time is accurate to < 1e-7 of the final value
    assert np.max(np.abs(rec["rate_rad_s"][:, 0] / rate_rad_s - 1.0)) < 1e-9
    assert np.max(np.abs(rec["friction_nm"][:, 0] - y_exact)) < 1e-7 * abs(y_exact[-1])
    y_eq = equilibrium_friction_nm(rate_rad_s, P)
    assert y_eq == pytest.approx(B2 / th, rel=1e-12)
    assert rec["friction_nm"][-1, 0] == pytest.approx(y_eq, rel=2e-2)   # u(100 t_half) = u0/101
    if abs(kw) >= 20:
        # well above the smoothing width the sliding friction is coulomb: beta2 * sign(w)
        assert y_eq == pytest.approx(math.copysign(B2, rate_rad_s), rel=1e-12)
    elif abs(kw) <= 0.5:
        # at low speed the smoothed signum makes the steady friction larger than beta2 (2.6x here)
        assert abs(y_eq) > 2.0 * B2


def test_WHL_002_equilibrium_is_a_fixed_point():
    """A wheel started in its sliding equilibrium (the WheelBatch default) stays there."""
    b = WheelBatch(wheel(inertia_kg_m2=1e15), 1, 2.0 / KS, dt_s=1e-3)
    y0 = float(b.y[0])
    b.run(5.0)
    assert float(b.y[0]) == pytest.approx(y0, rel=1e-9)


# --------------------------------------------------------------------------------------------
# Pre-sliding spring at rest
# --------------------------------------------------------------------------------------------

def test_WHL_003_small_torque_step_oscillates_at_rest_frequency():
    """From rest, a 1e-4 N-m step rings at sqrt(beta1 beta2^2/J - (D/2J)^2) = 7.456 rad/s
    (zero crossings of w, tolerance 1 %) and settles on y = step (the spring holds the torque)."""
    b = WheelBatch(P, 1, 0.0, dt_s=1e-3)
    rec = b.run(60.0, cmd_nm=1e-4, record_every_s=1e-3)
    t, w, y = rec["t_s"], rec["rate_rad_s"][:, 0], rec["friction_nm"][:, 0]
    zc = zero_crossings(t, w)
    zc = zc[zc < 20.0]
    assert len(zc) > 20
    omega = math.pi / np.mean(np.diff(zc))
    assert omega == pytest.approx(OMEGA_D, rel=0.01)
    assert omega == pytest.approx(7.45, rel=0.01)
    # linear step response w = F/(J w_d) e^(-a t) sin(w_d t): its first peak, to 1 %
    t_pk = math.atan(OMEGA_D / DECAY) / OMEGA_D
    w_pk = 1e-4 / (J * OMEGA_D) * math.exp(-DECAY * t_pk) * math.sin(OMEGA_D * t_pk)
    assert np.max(np.abs(w)) == pytest.approx(w_pk, rel=0.01)
    assert y[-1] == pytest.approx(1e-4, rel=0.01)


def test_WHL_003_small_oscillation_decays_at_D_over_2J():
    """A 1e-4 rad/s kick on an unstrained bearing decays at D/(2J) = 0.1047 1/s (tolerance 2 %):
    at this amplitude the Dahl spring is linear and only the viscous term dissipates."""
    b = WheelBatch(P, 1, 1e-4, dt_s=1e-3)
    b.y[:] = 0.0                     # at rest with an unstrained bearing, moving at 1e-4 rad/s
    rec = b.run(30.0, record_every_s=1e-3)
    t, w = rec["t_s"], rec["rate_rad_s"][:, 0]
    zc = zero_crossings(t, w)
    assert math.pi / np.mean(np.diff(zc)) == pytest.approx(OMEGA_D, rel=0.01)
    # envelope: the largest |w| between successive zero crossings
    peaks_t, peaks = [], []
    for a, c in zip(zc[:-1], zc[1:], strict=False):
        m = (t > a) & (t < c)
        i = np.argmax(np.abs(w[m]))
        peaks_t.append(t[m][i])
        peaks.append(abs(w[m][i]))
    slope = np.polyfit(peaks_t, np.log(peaks), 1)[0]
    assert -slope == pytest.approx(DECAY, rel=0.02)


# --------------------------------------------------------------------------------------------
# Eq. 3 as printed (literal square) against the sign-preserving form
# --------------------------------------------------------------------------------------------

def test_WHL_004_literal_square_runs_away_where_dahl_does_not():
    """Speeding up from 0.4/k under 0.1 N-m: tanh(k w) grows, so y tanh(k w) > beta2 and u < 0.
    The printed beta1 w u^2 keeps pushing y up (runaway: > 100 beta2 or non-finite); Dahl's
    beta1 w u |u| relaxes y toward beta2 / tanh(k w) and never exceeds its starting value."""
    w0 = 0.4 / KS
    out = {}
    for model in ("dahl", "dahl_literal"):
        p = wheel(friction_model=model)
        b = WheelBatch(p, 1, w0, dt_s=1e-4)
        b.y[:] = equilibrium_friction_nm(w0, p)   # sliding equilibrium below the smoothing width
        y0 = float(b.y[0])
        rec = b.run(2.0, cmd_nm=0.1, record_every_s=1e-3)
        out[model] = (y0, rec["friction_nm"][:, 0], rec["rate_rad_s"][:, 0])
    y0, y, w = out["dahl"]
    assert y0 == pytest.approx(B2 / math.tanh(0.4), rel=1e-12)
    assert np.all(np.isfinite(y))
    assert np.max(np.abs(y)) <= y0 * (1 + 1e-9)
    # sliding fast: y tends to the coulomb level from above (algebraically: u ~ 1/(beta1 * angle))
    assert B2 <= y[-1] <= 1.005 * B2
    assert np.all(np.diff(y) <= 1e-15)
    assert w[-1] > 20 * w0
    _, y_lit, _ = out["dahl_literal"]
    assert (not np.all(np.isfinite(y_lit))) or np.nanmax(np.abs(y_lit)) > 100 * B2


def test_WHL_004_literal_and_dahl_agree_while_u_positive():
    """Both forms are identical whenever y tanh(k w) < beta2 (here: a small spring oscillation)."""
    runs = []
    for model in ("dahl", "dahl_literal"):
        b = WheelBatch(wheel(friction_model=model), 1, 0.0, dt_s=1e-3)
        runs.append(b.run(10.0, amp_nm=B2, gamma_rad_s=22.0, record_every_s=0.01))
    np.testing.assert_array_equal(runs[0]["friction_nm"], runs[1]["friction_nm"])


# --------------------------------------------------------------------------------------------
# Coulomb model
# --------------------------------------------------------------------------------------------

def test_WHL_005_coulomb_friction_is_smoothed_sign():
    """coulomb: y = beta2 tanh(w / w_s) exactly, at every recorded sample."""
    p = wheel(friction_model="coulomb", inertia_kg_m2=1e9)
    for w0 in (1.0, -1.0, 5e-4, -2e-4, 0.0):
        b = WheelBatch(p, 1, w0, dt_s=1e-3)
        rec = b.run(0.1, record_every_s=0.01)
        w = rec["rate_rad_s"][:, 0]
        np.testing.assert_allclose(rec["friction_nm"][:, 0],
                                   B2 * np.tanh(w / p.coulomb_smoothing_rad_s), rtol=0, atol=1e-15)


def test_WHL_005_coulomb_coast_down_matches_closed_form():
    """Coast from 10 rad/s: J dw/dt = -beta2 - D w, so w(t) = (w0 + beta2/D) e^(-D t/J) - beta2/D
    (rel. 1e-7 while w >> w_s); with D = 0 the deceleration is the constant beta2/J, and the wheel
    then stops and stays stopped (|w| < 1e-9 rad/s)."""
    p = wheel(friction_model="coulomb")
    b = WheelBatch(p, 1, 10.0, dt_s=1e-3)
    rec = b.run(5.0, record_every_s=0.01)
    t, w = rec["t_s"], rec["rate_rad_s"][:, 0]
    w_exact = (10.0 + B2 / D) * np.exp(-D * t / J) - B2 / D
    np.testing.assert_allclose(w, w_exact, rtol=1e-7)
    # initial deceleration slope -(beta2 + D w0)/J from the reaction torque T_r = -J dw/dt
    assert rec["reaction_torque_nm"][0, 0] == pytest.approx(B2 + D * w[0], rel=1e-9)

    p0 = wheel(friction_model="coulomb", viscous_nm_s_rad=0.0)
    b = WheelBatch(p0, 1, 1.0, dt_s=1e-3)
    rec = b.run(4.0, record_every_s=0.01)
    t, w = rec["t_s"], rec["rate_rad_s"][:, 0]
    m = w > 0.05
    slope = np.polyfit(t[m], w[m], 1)[0]
    assert slope == pytest.approx(-B2 / J, rel=1e-6)
    t_stop = J / B2 * 1.0
    assert t_stop == pytest.approx(3.071, abs=1e-3)
    assert np.all(np.abs(w[t > t_stop + 0.2]) < 1e-9)


# Basilisk 2.12 reaction-wheel effector, same open-loop profile (docs/physics.md, "Coulomb option"):
# J 0.043, Coulomb 0.014 N-m, viscous 0.009 N-m-s/rad, from +0.05 rad/s under a constant command;
# time from the zero crossing to -0.01 rad/s, per command
BASILISK_CROSSING_S = {-0.0141: 10.91, -0.015: 0.443, -0.020: 0.0713}
BASILISK_TOL = 0.01


def coulomb_crossing_s(p, cmd_nm, dt_s, w0=0.05):
    """Time from rate 0 to rate -0.01 rad/s (linear interpolation between 1-step records)."""
    b = WheelBatch(p, 1, w0, dt_s=dt_s)
    rec = b.run(40.0 if cmd_nm > -0.0145 else 3.0, cmd_nm=cmd_nm, record_every_s=dt_s)
    t = np.r_[0.0, rec["t_s"]]
    w = np.r_[w0, rec["rate_rad_s"][:, 0]]

    def when(level):
        i = int(np.argmax(w <= level))
        assert i > 0 and w[i] <= level
        return t[i - 1] + (level - w[i - 1]) / (w[i] - w[i - 1]) * (t[i] - t[i - 1])

    return when(-0.01) - when(0.0)


def basilisk_wheel(**kw):
    return dataclasses.replace(P, friction_model="coulomb", inertia_kg_m2=0.043, beta2_nm=0.014,
                               viscous_nm_s_rad=0.009, **kw)


def test_WHL_006_coulomb_zero_crossing_matches_basilisk():
    """At the shipped width (1e-4 rad/s) the three crossing times agree with Basilisk within 1 %
    (measured -0.3 / +0.1 / +0.5 %), with the plant's own sub-steps at a 1 ms step. The old
    1e-3 rad/s width leaves zero early by more than 5 % on every profile (measured 13 / 14 / 7 %)."""
    p = basilisk_wheel()
    assert p.coulomb_smoothing_rad_s == 1e-4
    for cmd, ref in BASILISK_CROSSING_S.items():
        got = coulomb_crossing_s(p, cmd, 1e-3)
        assert got == pytest.approx(ref, rel=BASILISK_TOL), (cmd, got, ref)
    wide = basilisk_wheel(coulomb_smoothing_rad_s=1e-3)
    for cmd, ref in BASILISK_CROSSING_S.items():
        assert coulomb_crossing_s(wide, cmd, 1e-4) < (1.0 - 0.05) * ref


def test_WHL_006_coulomb_plant_picks_a_stable_step():
    """The tanh's stiff rate near zero, (beta2/w_s + D)/J = 3.3e3 1/s, makes RK4 unstable above
    0.86 ms; the kernel sub-steps a coulomb wheel to h |lambda| <= 0.5 (131 sub-steps of the
    vehicle's 20 ms), the Dahl models not at all. At 20 ms the trajectory through zero matches a
    1e-5 s reference within 1e-5 rad/s and the crossing time within 0.2 %."""
    p = basilisk_wheel()
    lam = (p.beta2_nm / p.coulomb_smoothing_rad_s + p.viscous_nm_s_rad) / p.inertia_kg_m2
    m = rk4_substeps(p, 0.02)
    assert m == math.ceil(0.02 * lam / 0.5) and 0.02 / m * lam <= 0.5
    assert rk4_substeps(P, 0.02) == 1 and rk4_substeps(dataclasses.replace(P, friction_model="dahl_literal"), 0.02) == 1
    runs = []
    for dt in (0.02, 1e-5):
        b = WheelBatch(p, 1, 0.05, dt_s=dt)
        runs.append(b.run(2.0, cmd_nm=-0.015, record_every_s=0.02)["rate_rad_s"][:, 0])
    assert np.all(np.isfinite(runs[0]))
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-5)
    fine = coulomb_crossing_s(p, -0.015, 1e-5)
    assert coulomb_crossing_s(p, -0.015, 2e-3) == pytest.approx(fine, rel=2e-3)


# --------------------------------------------------------------------------------------------
# Drive electronics limits
# --------------------------------------------------------------------------------------------

def test_DRV_010_motor_torque_clamped_to_limit():
    """Setpoint + dither never produce more than the motor torque limit (0.5 N-m), either sign."""
    tmax = P.motor_torque_limit_nm
    b = WheelBatch(P, 3, 0.0, dt_s=1e-3)
    rec = b.run(2.0, cmd_nm=np.array([2.0, -2.0, 0.45]), amp_nm=np.array([0.0, 0.0, 0.2]),
                gamma_rad_s=10.0, record_every_s=1e-3)
    tm = rec["motor_torque_nm"]
    assert np.all(tm[:, 0] == tmax)
    assert np.all(tm[:, 1] == -tmax)
    assert np.max(tm[:, 2]) == tmax
    assert np.min(tm[:, 2]) == pytest.approx(0.25, abs=1e-4)
    assert np.max(np.abs(tm)) <= tmax
    # the wheel accelerates by exactly the clamped torque (plus friction/drag), not the setpoint
    lim = WheelBatch(P, 1, 0.0, dt_s=1e-3)
    ref = WheelBatch(P, 1, 0.0, dt_s=1e-3)
    lim.run(1.0, cmd_nm=2.0)
    ref.run(1.0, cmd_nm=tmax)
    assert lim.w[0] == ref.w[0]


def test_DRV_011_speed_limit_removes_accelerating_torque_only():
    """At |w| >= max speed the drive gives no torque that would speed the wheel up; braking torque
    still acts. With D = 0 the wheel stops at max speed within one step's worth of acceleration."""
    p = wheel(viscous_nm_s_rad=0.0)
    wmax, tmax = p.max_speed_rad_s, p.motor_torque_limit_nm
    step = (tmax / J) * 1e-3
    for sgn in (1.0, -1.0):
        b = WheelBatch(p, 1, sgn * (wmax - 1.0), dt_s=1e-3)
        rec = b.run(3.0, cmd_nm=sgn * tmax, record_every_s=1e-3)
        w = rec["rate_rad_s"][:, 0]
        assert np.max(np.abs(w)) <= wmax + step
        assert np.abs(w[-1]) >= wmax - step - 1e-3
        over = np.abs(w) >= wmax
        assert over.any()
        assert np.all(rec["motor_torque_nm"][over, 0] == 0.0)
        # braking at max speed is allowed
        rec = b.run(0.1, cmd_nm=-sgn * tmax, record_every_s=1e-3)
        assert np.all(rec["motor_torque_nm"][:, 0] == -sgn * tmax)
        assert abs(b.w[0]) < wmax - 0.5


# --------------------------------------------------------------------------------------------
# Reaction torque, integrator, batch
# --------------------------------------------------------------------------------------------

def test_WHL_006_reaction_torque_integrates_to_momentum_change():
    """T_r = -J dw/dt: integral of the recorded T_r (Simpson, 1 ms samples) equals -J (w(T) - w(0))
    to 1e-6 of J max|w| over a dithered run that includes breakaway and sliding."""
    from scipy.integrate import simpson

    cmd, amp, gamma = 0.01, 0.03, 5.0
    b = WheelBatch(P, 1, 0.0, dt_s=1e-3)
    rec = b.run(10.0, cmd_nm=cmd, amp_nm=amp, gamma_rad_s=gamma, record_every_s=1e-3)
    t = np.concatenate([[0.0], rec["t_s"]])
    tr = np.concatenate([[-cmd], rec["reaction_torque_nm"][:, 0]])  # at rest, y = 0: T_r(0) = -T_m
    w = rec["rate_rad_s"][:, 0]
    assert np.max(np.abs(w)) > 0.2                        # the wheel actually slid
    impulse = simpson(tr, x=t)
    assert impulse == pytest.approx(-J * (w[-1] - 0.0), abs=1e-6 * J * np.max(np.abs(w)))


def test_WHL_006_wheel_model_reports_reaction_torque_and_motor_torque():
    m = WheelModel(P, rate_rad_s=0.0, dt_s=1e-3)
    m.advance(0.2, 0.05)
    y, w = m.friction_nm, m.rate_rad_s
    assert m.motor_torque_nm == 0.05
    assert m.reaction_torque_nm == pytest.approx(-(0.05 - y - D * w), rel=1e-12)
    assert m.t_s == pytest.approx(0.2)


def _final_state(dt_s: float) -> np.ndarray:
    b = WheelBatch(P, 2, 0.0, dt_s=dt_s)
    # wheel 0: spring regime (C2 = beta2 at 22 rad/s); wheel 1: breakaway and sliding (C2 = 3 beta2
    # at 2 rad/s plus a bias)
    b.run(4.0, cmd_nm=np.array([0.0, 0.005]), amp_nm=np.array([B2, 3 * B2]),
          gamma_rad_s=np.array([22.0, 2.0]))
    return np.concatenate([b.w, b.y])


def test_WHL_007_rk4_converges_fourth_order():
    """Spring regime (wheel 0): halving the step from 2 ms cuts the error of (w, y) at t = 4 s by 16
    (accepted 14..18; measured 15.9, 15.9). Sliding through the sharp tanh (wheel 1): the error
    falls at least 12x per halving from 4 ms to 1 ms (measured 89x, 1346x: pre-asymptotic). At the
    dither map's step 2.5 ms: error < 1e-8 (spring) and < 1e-6 (sliding), in rad/s and N-m. Reference: 1/64 of the coarsest step."""
    ref = _final_state(6.25e-5)
    errs = {dt: np.abs(_final_state(dt) - ref) for dt in (4e-3, 2e-3, 1e-3, 5e-4)}
    spring, slide = [0, 2], [1, 3]                        # (w0, w1, y0, y1) layout
    for a, c in ((2e-3, 1e-3), (1e-3, 5e-4)):
        ratio = np.max(errs[a][spring]) / np.max(errs[c][spring])
        assert 14.0 < ratio < 18.0, (a, ratio)
    for a, c in ((4e-3, 2e-3), (2e-3, 1e-3)):
        assert np.max(errs[a][slide]) >= 12.0 * np.max(errs[c][slide]), a
    e = np.abs(_final_state(2.5e-3) - ref)
    assert np.max(e[spring]) < 1e-8 and np.max(e[slide]) < 1e-6


def test_WHL_008_batch_equals_single_runs_bitwise():
    """One batched kernel call over wheels with different models, parameters and dither
    (fixed and chirped) gives exactly the single-wheel results."""
    params = [P, wheel(friction_model="dahl_literal"), wheel(friction_model="coulomb"),
              wheel(inertia_kg_m2=0.08, alpha=0.5), wheel(signum_rate_unit="rpm"), P]
    rates = np.array([0.0, 0.02, -1.0, 3.0, -0.2, 0.0])
    cmd = np.array([0.0, 0.01, 0.0, -0.02, 0.003, 0.001])
    amp = np.array([B2, 0.0, 2 * B2, B2, 0.5 * B2, B2])
    gam = np.array([22.0, 0.0, 5.0, 7.45, 1.0, 0.25])
    grate = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0725])
    batch = WheelBatch(params, rate_rad_s=rates, dt_s=2.5e-3)
    rb = batch.run(6.0, cmd, amp, gam, grate, record_every_s=0.05)
    for i, p in enumerate(params):
        s = WheelBatch(p, 1, rates[i], dt_s=2.5e-3)
        rs = s.run(6.0, cmd[i], amp[i], gam[i], grate[i], record_every_s=0.05)
        for key in ("rate_rad_s", "friction_nm", "reaction_torque_nm", "motor_torque_nm"):
            np.testing.assert_array_equal(rb[key][:, i], rs[key][:, 0], err_msg=f"{key} wheel {i}")
        assert batch.w[i] == s.w[0] and batch.y[i] == s.y[0]
    np.testing.assert_array_equal(rb["t_s"], rs["t_s"])


def test_WHL_009_param_row_packs_table():
    row = param_row(P)
    assert row[K.WP_J] == J and row[K.WP_B2] == B2
    assert row[K.WP_WMAX] == pytest.approx(6000 * 2 * math.pi / 60)
    rad = param_row(wheel(signum_rate_unit="rad_s", alpha=0.88))
    assert rad[K.WP_K] == pytest.approx(1 / 0.12)
    rpm = param_row(wheel(signum_rate_unit="rpm", alpha=0.88))
    assert rpm[K.WP_K] == pytest.approx(60 / (2 * math.pi) / 0.12)
    assert row[K.WP_MODEL] == {"dahl": K.DAHL, "dahl_literal": K.DAHL_LITERAL,
                               "coulomb": K.COULOMB}[P.friction_model]


def test_WHL_010_small_initial_rate_gives_finite_bounded_state():
    """A coasting wheel started at 1e-6 rad/s with no torque must stay finite and slow."""
    b = WheelBatch(P, 1, 1e-6, dt_s=1e-3)
    rec = b.run(1.0, record_every_s=1e-3)
    assert np.all(np.isfinite(rec["rate_rad_s"])) and np.all(np.isfinite(rec["friction_nm"]))
    assert np.max(np.abs(rec["rate_rad_s"])) < 1e-3
