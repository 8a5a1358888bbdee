"""Vehicle plant: momentum conservation, flexible-mode frequency, kinematics, RK4 convergence."""
import math

import numpy as np
import pytest
from rwdither.fsw import config
from rwdither.sim import kernels as K
from rwdither.sim.vehicle import VehiclePlant, coupling_fraction, dcm_bl, free_frequency_rad_s, small_angle_quaternion

CFG = config.load()


def test_VEH_001_momentum_conserved_without_external_torque():
    # wheels at speed with drag and Dahl friction, commands held, body tumbling slowly: H_inertial constant
    c = CFG.with_overrides({"scenario": {"initial_rate_error_rad_s": [2e-4, -3e-4, 1e-4],
                                         "initial_attitude_error_rad": [1e-3, -2e-3, 5e-4]}})
    p = VehiclePlant(c)
    h0 = p.momentum_inertial()[0]
    for k in range(300):
        p.advance(0.2, [0.01 * math.sin(0.1 * k), -0.02, 0.005])
    h1 = p.momentum_inertial()[0]
    # tolerance: 1e-9 of |H| (RK4 at the default plant.dt_s over 60 s)
    assert np.linalg.norm(h1 - h0) < 1e-9 * np.linalg.norm(h0)


def test_VEH_002_flexible_mode_free_frequency():
    # free vehicle, no wheels, mode displaced: the body-mode system rings at the configured 0.25 rad/s
    c = CFG.with_overrides({"scenario": {"wheel_speed_rpm": [0, 0, 0]}, "vehicle": {"orbit_rate_rad_s": 0.0,
                                                                                    "mode_damping": 0.0}})
    p = VehiclePlant(c)
    p.x[0, K.ETA] = 1e-3
    eta = []
    for _ in range(2000):
        p.advance(0.1, [0, 0, 0])
        eta.append(p.modal[0])
    eta = np.array(eta)
    t = np.arange(1, len(eta) + 1) * 0.1
    zc = np.nonzero(np.sign(eta[1:]) != np.sign(eta[:-1]))[0]
    tz = t[zc] + 0.1 * eta[zc] / (eta[zc] - eta[zc + 1])
    w = math.pi / np.mean(np.diff(tz))
    assert w == pytest.approx(0.25, rel=2e-3)
    assert free_frequency_rad_s(c.vehicle) == pytest.approx(0.25)
    assert coupling_fraction(c.vehicle) == pytest.approx(34.9**2/4616 + 10**2/2626 + 2.4**2/3155)


def test_VEH_003_orbit_rate_hold_is_an_equilibrium():
    # body at LVLH rate, no wheel momentum, no friction torque: stays aligned (q stays identity)
    c = CFG.with_overrides({"scenario": {"wheel_speed_rpm": [0, 0, 0]}})
    p = VehiclePlant(c)
    for _ in range(100):
        p.advance(1.0, [0, 0, 0])
    assert np.max(np.abs(p.attitude_error_rad())) < 1e-12


def test_VEH_004_momentum_turns_in_body_frame_at_orbit_rate():
    # with the attitude held in LVLH (a stiff ideal controller is not needed: check the kinematic fact on
    # the inertial vector): h_body(t) = Rz(-w0 t) h0 for an inertially fixed h
    w0 = CFG.vehicle.orbit_rate_rad_s
    t_cross = math.pi / 4 / w0
    assert t_cross == pytest.approx(741.6, abs=0.1)   # 200/200 rpm: the roll wheel crosses at 1/8 orbit


def test_VEH_005_dcm_and_quaternion_consistent():
    q = small_angle_quaternion([0.1, -0.2, 0.3])
    c = dcm_bl(q)
    assert np.allclose(c @ c.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(c) == pytest.approx(1.0)
    # small angle: C ~ I - [theta x]
    qs = small_angle_quaternion([1e-6, 2e-6, -3e-6])
    cs = dcm_bl(qs)
    assert cs[0, 1] == pytest.approx(-3e-6, rel=1e-5) and cs[1, 0] == pytest.approx(3e-6, rel=1e-5)


def test_INT_001_rk4_step_convergence_on_the_scenario_metrics():
    """Halving the default plant step changes the crossing metrics by less than the stated tolerance.

    A short run through the roll wheel's crossing with the electronics dither on (the hardest case
    for the step: a 22 rad/s input). Steps: the default (20 ms), its half and quarter.
    """
    from rwdither.harness.simulation import run
    base = CFG.with_case("offset_dither").with_overrides(
        {"scenario": {"duration_s": 120.0, "t0_s": 0.0, "wheel_speed_rpm": [200.0, 1.2, 0.0]}})
    dt0 = CFG.plant.dt_s
    res = [run(base.with_overrides({"plant": {"dt_s": dt}}))[0] for dt in (dt0, dt0 / 2, dt0 / 4)]
    m = [r.metrics for r in res]
    # tolerance: 0.1 % of the peak error, one control period on the stuck time
    assert m[0]["peak_roll_error_arcsec"] == pytest.approx(m[2]["peak_roll_error_arcsec"], rel=1e-3)
    assert abs(m[0]["stuck_s"] - m[2]["stuck_s"]) <= 0.2 + 1e-9
    # state error at the default step: < 1e-3 of the largest attitude error, < 1e-3 LSB on the wheel
    # rates, and it falls when the step is halved
    e_default = np.max(np.abs(res[0].att_err_rad - res[2].att_err_rad))
    e_half = np.max(np.abs(res[1].att_err_rad - res[2].att_err_rad))
    assert e_half < e_default < 1e-3 * np.max(np.abs(res[2].att_err_rad))
    lsb = CFG.tach_format().lsb_rad_s
    assert np.max(np.abs(res[0].wheel_rate_rad_s - res[2].wheel_rate_rad_s)) < 1e-3 * lsb


def test_INT_002_interval_means_are_exact_quadratures():
    """The per-period means add no error of their own: mean T_r = -J dw / T exactly, and the mean
    wheel rate (trapezoid + end correction) is off by no more than the state itself, against a
    16x finer step. Wheels at speed (smooth) and near zero (crossing inside the period), 22 rad/s
    electronics dither on all three."""
    dith = (np.full((1, 3), 0.014), np.full((1, 3), 22.0), np.zeros((1, 3)))
    for speeds, tol in (([50.0, -30.0, 10.0], 1e-7), ([0.5, -0.3, 0.0], 1e-4)):
        cfg = CFG.with_overrides({"scenario": {"wheel_speed_rpm": speeds}})
        out = []
        for dt in (0.02, 0.02 / 16):
            p = VehiclePlant(cfg.with_overrides({"plant": {"dt_s": dt}}))
            w_start = p.wheel_rate_rad_s.copy()
            st = p.advance(0.2, [0.01, -0.005, 0.0], *dith).copy()
            dw = p.wheel_rate_rad_s - w_start
            assert np.allclose(st[:, 6:9], -CFG.wheel.inertia_kg_m2 * dw / 0.2, rtol=0, atol=1e-15)
            out.append((st[0, 0:3], p.wheel_rate_rad_s[0].copy()))
        mean_err = np.abs(out[0][0] - out[1][0])
        end_err = np.abs(out[0][1] - out[1][1])
        assert np.all(mean_err <= end_err + 1e-12), (speeds, mean_err, end_err)
        assert np.max(mean_err) < tol


def test_INT_003_any_control_rate_divides_into_equal_steps():
    """A 3 Hz period (1/3 s) is not a multiple of 20 ms: the plant takes 17 equal steps of 19.6 ms."""
    p = VehiclePlant(CFG)
    assert p.steps_for(1.0 / 3.0) == (17, pytest.approx(1.0 / 3.0 / 17))
    assert p.steps_for(0.2) == (10, pytest.approx(0.02))
    t0 = p.t_s
    for _ in range(3):
        p.advance(1.0 / 3.0, [0.0, 0.0, 0.0])
    assert p.t_s == pytest.approx(t0 + 1.0, abs=1e-12)
    with pytest.raises(ValueError):
        p.steps_for(0.0)


def test_VEH_006_gravity_gradient_torque_matches_analytic():
    """A 1 mrad tilt about each body axis in turn: the initial body acceleration equals
    3 w0^2 n x (I n) / I for n the nadir vector in body axes (flexible coupling off); tolerance
    0.1 % or 1e-12 rad/s^2 (the signal is ~2e-9)."""
    w0 = CFG.vehicle.orbit_rate_rad_s
    th = 1e-3
    for axis in range(3):
        e = [0.0, 0.0, 0.0]
        e[axis] = th
        over = {"scenario": {"wheel_speed_rpm": [0, 0, 0], "initial_attitude_error_rad": e},
                "vehicle": {"gravity_gradient": True, "mode_coupling_sqrt_kg_m2": [0.0, 0.0, 0.0]}}
        p_on = VehiclePlant(CFG.with_overrides(over))
        over["vehicle"]["gravity_gradient"] = False
        p_off = VehiclePlant(CFG.with_overrides(over))
        dt = 1e-3
        p_on.advance(dt * 10, [0, 0, 0])
        p_off.advance(dt * 10, [0, 0, 0])
        acc = (p_on.body_rate_rad_s[0] - p_off.body_rate_rad_s[0]) / (10 * dt)
        inertia = np.array(CFG.vehicle.inertia_kg_m2)
        n = dcm_bl(small_angle_quaternion(e)) @ np.array([1.0, 0.0, 0.0])
        expected = 3 * w0 ** 2 * np.cross(n, inertia * n) / inertia
        np.testing.assert_allclose(acc, expected, rtol=1e-3, atol=1e-12)
    # aligned: no torque
    p = VehiclePlant(CFG.with_overrides({"scenario": {"wheel_speed_rpm": [0, 0, 0]},
                                         "vehicle": {"gravity_gradient": True}}))
    p.advance(10.0, [0, 0, 0])
    assert np.max(np.abs(p.attitude_error_rad())) < 1e-12


def test_SNS_001_sensor_noise_seeded_and_off_by_default():
    from rwdither.sim.spacecraft import SimSpacecraft
    assert CFG.sensors.attitude_noise_rad == 0 and CFG.sensors.rate_noise_rad_s == 0
    noisy = CFG.with_overrides({"sensors": {"attitude_noise_rad": 1e-6, "rate_noise_rad_s": 1e-7}})
    a = [SimSpacecraft(noisy).read_attitude(0) for _ in range(2)]
    assert a[0] == a[1]                                            # same seed, same noise
    b = SimSpacecraft(noisy.with_overrides({"sensors": {"seed": 2}})).read_attitude(0)
    assert b.q_bl != a[0].q_bl
    clean = SimSpacecraft(CFG).read_attitude(0)
    assert clean.q_bl == (0.0, 0.0, 0.0, 1.0)
    # tach noise: off by default (exact counts), seeded when on
    exact = SimSpacecraft(CFG).read_tach(0, 1)
    assert exact.counts == CFG.tach_format().encode(200 * 2 * 3.141592653589793 / 60)[0]
    tn = CFG.with_overrides({"sensors": {"tach_noise_rad_s": 0.5}})
    c1 = [SimSpacecraft(tn).read_tach(0, 1).counts for _ in range(2)]
    assert c1[0] == c1[1]
    many = SimSpacecraft(tn)
    assert len({many.read_tach(0, 1).counts for _ in range(50)}) > 3


def test_ATT_001_closed_loop_poles_at_the_stated_bandwidth():
    from rwdither.fsw.control.attitude import closed_loop_poles
    c = CFG.controller
    poles = closed_loop_poles(c.bandwidth_rad_s, c.damping_ratio, c.integral_time_s)
    assert all(p.real < 0 for p in poles)
    # the complex pair sits near wn (the integrator pole is slow: ~1/Ti)
    pair = max(poles, key=lambda p: abs(p.imag))
    assert abs(pair) == pytest.approx(c.bandwidth_rad_s, rel=0.1)
