"""Flight software unit tests: tach decoding, compensation window and sign rules, dither, limiter,
validator, rate group. Pure step functions called directly (no threads, no sleeping)."""
import math
from dataclasses import replace

import numpy as np
import pytest
from flight import fsw_step  # noqa: I001
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.clock import SimClock
from rwdither.fsw.control.compensation import CompState, compensation_step
from rwdither.fsw.control.limiter import limit_torque
from rwdither.fsw.health.validator import ValidatorState, Verdict, validate_tach
from rwdither.fsw.interfaces import SampleStatus, TachSample
from rwdither.fsw.scheduler import RateGroup
from rwdither.fsw.telemetry.channels import record_columns

CFG = config.load()
P = CFG.compensation
FMT = CFG.tach_format()
LSB = FMT.lsb_rad_s


def comp(p=P, **kw):
    return replace(p, **kw)


def test_COMP_003_window_is_one_lsb_with_truncating_tach():
    # decoded rates are multiples of one LSB: only a reading of 0 is inside |w| < 0.1534
    assert P.window_rad_s == pytest.approx(LSB, rel=1e-3)
    for counts, inside in [(0, True), (1, False), (2, False)]:
        w = FMT.decode(counts, 0)
        _, out = compensation_step(CompState(), P, True, w, 0, -0.001, 0.0)
        assert out.in_window is inside


def test_COMP_004_sign_rules_inside_window():
    # wheel came from positive rate (last reading +1 LSB), controller now asks for negative torque
    st, _ = compensation_step(CompState(), P, True, LSB, 0, -0.002, 0.0)
    rules = {"command": -1, "last_nonzero": +1}
    for rule, expected in rules.items():
        p = comp(sign_rule=rule)
        _, out = compensation_step(st, p, True, 0.0, 0, -0.002, 0.2)
        assert out.sign == expected, rule
        assert out.offset_nm == pytest.approx(expected * p.offset_nm)
    # sign_bit: the tach's direction bit decides even at zero magnitude
    p = comp(sign_rule="sign_bit")
    assert compensation_step(st, p, True, 0.0, 1, +0.002, 0.2)[1].sign == -1
    assert compensation_step(st, p, True, 0.0, 0, -0.002, 0.2)[1].sign == +1


def test_COMP_004_command_rule_keeps_last_sign_when_request_is_zero():
    st, _ = compensation_step(CompState(), P, True, 0.0, 0, -0.002, 0.0)
    _, out = compensation_step(st, P, True, 0.0, 0, 0.0, 0.2)
    assert out.sign == -1


def test_COMP_002_coulomb_ff_only_outside_window_and_offset_only_inside():
    p = comp(coulomb_ff=True, offset=True)
    _, out = compensation_step(CompState(), p, True, 3 * LSB, 0, 0.01, 0.0)
    assert out.coulomb_nm == pytest.approx(p.coulomb_nm) and out.offset_nm == 0.0
    _, out = compensation_step(CompState(), p, True, -3 * LSB, 1, 0.01, 0.0)
    assert out.coulomb_nm == pytest.approx(-p.coulomb_nm)
    _, out = compensation_step(CompState(), p, True, 0.0, 0, 0.01, 0.0)
    assert out.coulomb_nm == 0.0 and out.offset_nm == pytest.approx(p.offset_nm)


def test_COMP_001_viscous_ff_uses_measured_rate():
    _, out = compensation_step(CompState(), P, True, 10 * LSB, 0, 0.0, 0.0)
    assert out.viscous_nm == pytest.approx(P.viscous_nm_s_rad * 10 * LSB)


def test_COMP_008_disabled_wheel_gets_nothing():
    _, out = compensation_step(CompState(), P, False, 0.0, 0, 0.01, 0.0)
    assert out.total_fsw_nm == 0.0 and not out.dither_enabled


def _dither_series(p, n, dt, rate_fn):
    st = CompState()
    vals, elec = [], []
    for k in range(n):
        t = k * dt
        st, out = compensation_step(st, p, True, rate_fn(t), 0, -0.001, t)
        vals.append(out.dither_fsw_nm)
        elec.append(out)
    return np.array(vals), elec


def test_COMP_005_fsw_dither_gated_to_window_and_phase_from_entry():
    p = comp(dither_placement="fsw", offset=False)
    dt = 0.2
    rate = lambda t: 0.0 if 10.0 <= t < 30.0 else 1.0  # noqa: E731
    vals, _ = _dither_series(p, 200, dt, rate)
    t = np.arange(200) * dt
    outside = (t < 10.0) | (t >= 30.0)
    assert np.all(vals[outside] == 0.0)
    inside = ~outside
    expected = p.dither_amplitude_nm * np.sin(p.dither_freq_rad_s * (t[inside] - 10.0))
    np.testing.assert_allclose(vals[inside], expected, atol=1e-15)


def test_COMP_005_dither_is_zero_mean_over_whole_periods():
    """Both placements, as the flight code produces them (the window held for 200 s at 5 Hz).

    electronics: the generator the flight code's WheelCommand describes, evaluated continuously,
    integrates to zero over whole periods (tolerance 1e-6 of the amplitude: trapezoid error);
    fsw: the 5 Hz samples have a mean bounded by the geometric sum, 1 / (N |sin(gamma T / 2)|)
    of the amplitude, so it vanishes as 1/N.
    """
    fs = FlightSoftware(FlightTables.from_config(CFG.with_case("offset_dither"), attitude=False), 1)
    cmds = []
    for k in range(1000):
        t = k * 0.2
        c, _ = fsw_step(fs, t, [TachSample(t, 0, 0, k)], request_nm=[-0.001])
        cmds.append(c[0])
    gen = cmds[-1]
    assert gen.dither_enabled and gen.dither_t0_s == 0.0
    assert all(c.dither_enabled and c.dither_t0_s == gen.dither_t0_s for c in cmds)  # one phase
    n_per = 50
    t = np.linspace(0.0, 2 * math.pi / gen.dither_freq_rad_s * n_per, 200001)
    s = np.array([gen.electronics_dither_nm(x) for x in t])
    assert np.max(np.abs(s)) == pytest.approx(gen.dither_amplitude_nm, rel=1e-6)
    assert abs(np.trapezoid(s, t) / t[-1]) < 1e-6 * gen.dither_amplitude_nm

    p = comp(dither_placement="fsw", offset=False)
    vals, _ = _dither_series(p, 1000, 0.2, lambda t: 0.0)
    bound = p.dither_amplitude_nm / (len(vals) * abs(math.sin(p.dither_freq_rad_s * 0.2 / 2)))
    assert np.max(np.abs(vals)) > 0.9 * p.dither_amplitude_nm
    assert abs(np.mean(vals)) <= bound


def test_COMP_007_placements_differ_electronics_sends_generator_fsw_sends_samples():
    pe, pf = comp(dither_placement="electronics"), comp(dither_placement="fsw")
    _, oe = compensation_step(CompState(in_window=True, dither_t0_s=0.0), pe, True, 0.0, 0, -0.001, 1.0)
    _, of = compensation_step(CompState(in_window=True, dither_t0_s=0.0), pf, True, 0.0, 0, -0.001, 1.0)
    assert oe.dither_enabled and oe.dither_fsw_nm == 0.0 and oe.dither_amplitude_nm == pe.dither_amplitude_nm
    assert not of.dither_enabled and of.dither_fsw_nm == pytest.approx(
        pf.dither_amplitude_nm * math.sin(pf.dither_freq_rad_s * 1.0))


def test_COMP_007_fsw_dither_at_5hz_aliases_22_rad_s():
    # sampled at 5 Hz (31.4 rad/s), a 22 rad/s sinusoid shows up at |22 - 31.4| = 9.4 rad/s
    p = comp(dither_placement="fsw", offset=False)
    vals, _ = _dither_series(p, 4096, 0.2, lambda t: 0.0)
    spec = np.abs(np.fft.rfft(vals))
    f = np.fft.rfftfreq(len(vals), 0.2) * 2 * math.pi
    assert f[np.argmax(spec)] == pytest.approx(2 * math.pi * 5 - 22.0, abs=0.05)


def test_COMP_006_dither_deterministic():
    p = comp(dither_placement="fsw")
    a, _ = _dither_series(p, 300, 0.2, lambda t: 0.0 if t > 7 else 1.0)
    b, _ = _dither_series(p, 300, 0.2, lambda t: 0.0 if t > 7 else 1.0)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("limit", [0.01, 0.14, 0.5])
def test_LIM_001_limiter_never_passes_the_limit(limit):
    rng = np.random.default_rng(3)
    for torque in np.concatenate([rng.normal(0, 2 * limit, 2000), [np.inf, -np.inf, np.nan, 1e300]]):
        for amp in (0.0, 0.3 * limit, 2 * limit, np.nan):
            t, a, _ = limit_torque(float(torque), float(amp), limit, True)
            assert abs(t) + a <= limit * (1 + 1e-12)
            assert math.isfinite(t) and math.isfinite(a)


def test_LIM_002_gate_closed_means_zero():
    assert limit_torque(0.1, 0.01, 0.14, False) == (0.0, 0.0, False)


def test_HLT_001_validator_rejects_stale_timeout_range_status():
    st = ValidatorState()
    s = TachSample(1.0, 10, 0, 5)
    st, v, r = validate_tach(st, s, 1.0, 0.5, FMT)
    assert v == Verdict.OK and r == pytest.approx(10 * LSB)
    assert validate_tach(st, s, 1.2, 0.5, FMT)[1] == Verdict.STALE_SEQ
    assert validate_tach(st, TachSample(0.1, 10, 0, 6), 1.2, 0.5, FMT)[1] == Verdict.TIMEOUT
    assert validate_tach(st, TachSample(1.2, 5000, 0, 7), 1.2, 0.5, FMT)[1] == Verdict.RANGE
    assert validate_tach(st, TachSample(1.2, 1, 0, 8, SampleStatus.ERROR), 1.2, 0.5, FMT)[1] == Verdict.DEVICE_STATUS
    assert validate_tach(st, None, 1.2, 0.5, FMT)[1] == Verdict.MISSING


def test_HLT_002_failsafe_zeroes_only_the_wheel_with_bad_tach_and_counts_it():
    fs = FlightSoftware(FlightTables.from_config(CFG, attitude=False), 2)
    good = TachSample(0.0, 10, 0, 0)
    cmds, rec = fsw_step(fs, 0.0, [good, None], request_nm=[0.05, 0.05])
    assert cmds[0].torque_nm != 0.0 and cmds[0].enable
    assert cmds[1].torque_nm == 0.0 and not cmds[1].enable
    assert rec["tach_rejects"] == 1 and rec["tach_verdict_1"] == int(Verdict.MISSING)
    # the same (stale) sample again: now wheel 0 is zeroed too
    cmds, rec = fsw_step(fs, 0.2, [good, None], request_nm=[0.05, 0.05])
    assert cmds[0].torque_nm == 0.0 and rec["tach_rejects"] == 3
    assert any(e[2] == "TACH_REJECTED" for e in fs.events.drain())


def test_SCH_001_rate_group_absolute_deadlines_and_slips():
    clk = SimClock(0.0)
    rg = RateGroup(clk, 5.0, t0_s=0.0)
    ts = []
    for _ in range(5):
        k, t = rg.wait_next()
        ts.append(t)
    assert ts == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8]) and rg.slips == 0
    clk.advance(0.55)               # the cycle at 0.8 overran to 1.35: 1.0 and 1.2 are missed
    k, t = rg.wait_next()
    assert t == pytest.approx(1.4) and k == 7 and rg.slips == 2
    k, t = rg.wait_next()
    assert t == pytest.approx(1.6) and rg.slips == 2   # no burst of catch-up cycles


def test_SCH_002_rate_group_never_drifts():
    clk = SimClock(0.0)
    rg = RateGroup(clk, 3.0, t0_s=0.0)
    for _ in range(30000):
        k, t = rg.wait_next()
        clk.advance(0.01)
    assert t == pytest.approx(29999 / 3.0, abs=1e-9)


def test_SCH_003_cycle_lag_measured_and_logged_in_the_record():
    """The rate group reports how late each cycle starts (a real clock wakes up late; a cycle
    later than a period is skipped as a slip instead); the flight code logs it (cycle timing)."""
    class LateClock(SimClock):
        def sleep_until(self, t_s: float) -> None:     # wakes 3 ms after the deadline
            super().sleep_until(t_s + 0.003)

    clk = LateClock(0.0)
    rg = RateGroup(clk, 5.0, t0_s=0.0)
    lags = []
    for _ in range(5):
        k, t = rg.wait_next()
        lags.append(rg.lag_s)
    assert (k, t) == (4, pytest.approx(0.8)) and rg.slips == 0
    assert lags == pytest.approx([0.003] * 5) and rg.max_lag_s == pytest.approx(0.003)
    fs = FlightSoftware(FlightTables.from_config(CFG, attitude=False), 1)
    _, rec = fsw_step(fs, t, [TachSample(t, 3, 0, 1)], request_nm=[0.0], slips=rg.slips, lag_s=rg.lag_s)
    assert rec["lag_s"] == pytest.approx(0.003)
    assert "lag_s" in record_columns(3)


def test_APP_003_flight_code_is_deterministic():
    def run():
        fs = FlightSoftware(FlightTables.from_config(CFG.with_case("offset_dither_fsw"), attitude=False), 1)
        out = []
        for k in range(200):
            counts = max(0, 3 - k // 20)
            _, rec = fsw_step(fs, k * 0.2, [TachSample(k * 0.2, counts, 0, k)], request_nm=[-0.002])
            out.append(rec)
        return out
    assert run() == run()


def test_COMP_009_estimator_uses_bin_centre_outside_window():
    p = comp(rate_estimator=True)
    _, out = compensation_step(CompState(), p, True, 3 * LSB, 0, 0.0, 0.0, 0.5 * LSB)
    assert out.viscous_nm == pytest.approx(p.viscous_nm_s_rad * 3.5 * LSB)
    _, out = compensation_step(CompState(), p, True, -3 * LSB, 1, 0.0, 0.0, 0.5 * LSB)
    assert out.viscous_nm == pytest.approx(-p.viscous_nm_s_rad * 3.5 * LSB)
    _, out = compensation_step(CompState(), comp(rate_estimator=False), True, 3 * LSB, 0, 0.0, 0.0, 0.5 * LSB)
    assert out.viscous_nm == pytest.approx(P.viscous_nm_s_rad * 3 * LSB)


def test_COMP_009_estimator_extrapolates_the_tach_ramp_through_the_window():
    """Readings 3, 2, 1, 0 LSB with edges every 5 s: inside the window the estimate continues the
    ramp at LSB / 5 s through zero and clamps at the window edge."""
    p = comp(rate_estimator=True, sign_rule="estimate")
    st = CompState()
    est = {}
    for k in range(200):
        t = 0.2 * k
        counts = max(0, 3 - int(t // 5.0))
        st, out = compensation_step(st, p, True, counts * LSB, 0, -0.001, t, 0.5 * LSB)
        est[round(t, 1)] = (out.rate_est_rad_s, out.sign, out.in_window)
    assert est[15.0][2] and est[15.0][0] == pytest.approx(p.window_rad_s)       # entry: one LSB
    assert est[17.6][0] == pytest.approx(p.window_rad_s * (1 - 2.6 / 5.0), rel=1e-9)
    assert est[17.6][1] == +1
    assert est[22.6][0] < 0 and est[22.6][1] == -1                              # through zero: sign flips
    assert est[39.8][0] == pytest.approx(-p.window_rad_s)                        # clamped


def test_COMP_009_estimator_without_known_edges_estimates_zero():
    p = comp(rate_estimator=True)
    _, out = compensation_step(CompState(), p, True, 0.0, 0, -0.001, 5.0, 0.5 * LSB)
    assert out.rate_est_rad_s == 0.0 and out.viscous_nm == 0.0
