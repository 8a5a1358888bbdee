"""In-flight friction estimation (fsw.control.adaptive, REQ ADP-001..008; docs/adaptive.md)."""
import copy
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables, StateError
from rwdither.fsw.config import ConfigError
from rwdither.fsw.control import adaptive as adp
from rwdither.fsw.interfaces import CycleInputs, TachSample

CFG = config.load().with_case("adaptive")
A = CFG.compensation.adaptive
J = CFG.wheel.inertia_kg_m2
LSB = CFG.tach_format().lsb_rad_s
DT = 0.2


def _fly(b2, d, quantized, n=3700, w0=20.9, accel=-0.028, p=A, prior_comp=None, hook=None):
    """A wheel on a fixed base sliding from ``w0`` under a commanded torque that decelerates it at
    ``accel`` (plus a slow wobble), integrated exactly (J dw/dt = T - b2 - D w between cycles), read
    by a 12-bit truncating tach (``quantized``) or exactly; -> the estimator's last state."""
    pr = adp.make_prior(p, prior_comp or CFG.compensation, J, LSB, quantized, DT)
    s = adp.initial_state(pr)
    w, t = w0, 0.0
    for k in range(n):
        r = math.floor(abs(w) / LSB) * LSB * (1 if w >= 0 else -1) if quantized else w
        valid, torque = True, J * accel + b2 * (1 if w > 0 else -1) + d * w + 0.001 * math.sin(0.05 * t)
        if hook is not None:
            valid, torque = hook(k, w, valid, torque)
        s, _ = adp.adapt_step(s, p, pr, r, valid, True, t, False)
        s = adp.record_command(s, torque, valid)
        a = d / J
        w_inf = (torque - b2 * (1 if w > 0 else -1)) / d
        w = w_inf + (w - w_inf) * math.exp(-a * DT)
        t += DT
    return s, pr


def test_ADP_001_converges_on_a_noiseless_sliding_wheel_to_the_analytic_values():
    """Exact rates (no quantization), a wheel 10 % off the configured beta2 and D, decelerating from
    20.9 rad/s to the reversal (740 s). Without forgetting (drift_sd_rel_per_hour 0) both are found to
    1e-4 (measured 1e-5: the prior's residual weight) and the converged event's 1-sigma is reached.
    With the default forgetting (D may drift, and at 20 rad/s a drift of D hides beta2 20 times over)
    beta2 becomes observable only as the rate nears zero: within 0.5 % by the reversal (measured
    0.10 %), through the 12-bit tach within 1 % (measured 0.54 %, D 0.52 %)."""
    b2, d = 0.014 * 1.1, 0.009 * 0.9
    still = A.__class__(**{**A.__dict__, "drift_sd_rel_per_hour": 0.0})
    s, _ = _fly(b2, d, quantized=False, p=still)
    assert abs(s.coulomb_nm / b2 - 1) < 1e-4 and abs(s.viscous_nm_s_rad / d - 1) < 1e-4
    assert s.status == adp.LEARNING and s.updates > 50 and s.converged == 1
    for quantized, tol in ((False, 5e-3), (True, 1e-2)):
        s, _ = _fly(b2, d, quantized=quantized)
        assert abs(s.coulomb_nm / b2 - 1) < tol and abs(s.viscous_nm_s_rad / d - 1) < tol, quantized


def test_ADP_002_never_fed_inside_the_window_or_through_a_fault():
    """Inside min_rate_rad_s (the zero-rate window and its margin) and on faulted cycles (tach
    rejected) the torques sent are absurd (0.3 N-m against ~0.06): the estimates stay exactly where
    they were, so nothing of those cycles was learned; the same absurd torques on valid sliding
    cycles move the estimates (the check would fail if they were fed)."""
    b2, d = 0.014, 0.009
    clean, _ = _fly(b2, d, quantized=True, n=1500)
    pr = adp.make_prior(A, CFG.compensation, J, LSB, True, DT)
    held = clean._replace(status=adp.LEARNING)
    s = held
    for k in range(300):                       # |tach| 0.15-0.31 rad/s: inside the learning margin
        t = 300.0 + DT * k
        s, _ = adp.adapt_step(s, A, pr, LSB * (1 + k % 2), True, True, t, False)
        s = adp.record_command(s, 0.3, True)
    assert (s.coulomb_nm, s.viscous_nm_s_rad, s.p11, s.p22) == (held.coulomb_nm, held.viscous_nm_s_rad, held.p11,
                                                                 held.p22)
    assert s.status == adp.FROZEN and s.updates == held.updates
    s = held
    for k in range(300):                       # sliding, but every tach sample rejected: hold
        t = 300.0 + DT * k
        s, ev = adp.adapt_step(s, A, pr, 10.0 - 0.01 * k, False, True, t, False)
        s = adp.record_command(s, 0.3, False)
        assert ev == ("fault" if k == 0 else "")
    assert (s.coulomb_nm, s.viscous_nm_s_rad, s.updates) == (held.coulomb_nm, held.viscous_nm_s_rad, held.updates)
    assert s.status == adp.FAULT
    s = held
    for k in range(300):                       # the same cycles with the tach valid: they are learned
        t = 300.0 + DT * k
        s, _ = adp.adapt_step(s, A, pr, LSB * round((10.0 - 0.01 * k) / LSB), True, True, t, False)
        s = adp.record_command(s, 0.3, True)
    assert abs(s.coulomb_nm - held.coulomb_nm) > 1e-4 and s.updates > held.updates
    reset = A.__class__(**{**A.__dict__, "on_fault": "reset"})
    s, ev = adp.adapt_step(held, reset, pr, 10.0, True, False, 300.0, False)     # drive disabled (SAFE)
    assert ev == "reset" and (s.coulomb_nm, s.viscous_nm_s_rad, s.p11) == (pr.coulomb_nm, pr.viscous_nm_s_rad, pr.p11)

    def fault_once(k, w, valid, torque):       # one rejected sample with an absurd torque before it
        return (k != 800), (0.3 if k == 799 else torque)
    f, _ = _fly(b2, d, quantized=True, n=1500, hook=fault_once)
    assert abs(f.coulomb_nm / b2 - 1) < 5e-3      # the interval into the fault was not learned


_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, LSB, -LSB, 0.5, -0.5]),
                    st.integers(-200, 200).map(lambda n: n * LSB), st.floats(-30, 30))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(_floats, st.booleans(), st.booleans(), st.one_of(st.floats(), st.floats(0.0, 1.0)),
                          _floats, st.booleans(), st.booleans()), max_size=60),
       st.sampled_from(["hold", "reset"]))
def test_ADP_003_estimates_stay_finite_and_within_bounds_whatever_the_inputs(steps, on_fault):
    """Any tach and command sequence (NaN, infinities, huge values, any time steps, faults) keeps the
    estimates finite and within the configured bounds and the covariance positive definite."""
    p = A.__class__(**{**A.__dict__, "on_fault": on_fault, "block_s": 0.5})
    pr = adp.make_prior(p, CFG.compensation, J, LSB, True, DT)
    s = adp.initial_state(pr)
    t = 0.0
    for rate, valid, enabled, dt, torque, usable, delay in steps:
        t = t + dt if math.isfinite(t + dt) else t
        s, ev = adp.adapt_step(s, p, pr, rate, valid, enabled, t, delay)
        s = adp.record_command(s, torque if math.isfinite(torque) else 0.0, usable)
        assert p.coulomb_min_nm <= s.coulomb_nm <= p.coulomb_max_nm
        assert p.viscous_min_nm_s_rad <= s.viscous_nm_s_rad <= p.viscous_max_nm_s_rad
        assert s.p11 > 0 and s.p22 > 0 and s.p11 * s.p22 > s.p12 ** 2 and math.isfinite(s.p12)
        assert ev in ("", "start", "resume", "converged", "frozen:rate", "frozen:interval", "bound", "fault",
                      "reset", "rejected")
        s1, s2 = adp.sd(s)
        assert math.isfinite(s1) and math.isfinite(s2)


def test_ADP_004_an_adaptive_run_logs_its_estimates_and_replays_with_zero_differences(tmp_path, capsys):
    """A 120 s adaptive sim: the estimate channels and the estimator's events are logged, the log
    reads back, and ``rwdither replay`` gives 0 differences (outputs and events)."""
    from rwdither.fsw.telemetry.events_log import events_path_for, read_events
    from rwdither.ground.logs import read_log
    from rwdither.tools.cli import main
    log = tmp_path / "a.log.csv"
    assert main(["sim", "--case", "adaptive", "--set", "scenario.duration_s=120", "--no-plots", "--out",
                 str(tmp_path), "--log", str(log), "--json"]) == 0
    capsys.readouterr()
    ld = read_log(log)
    est = np.asarray(ld.data["adapt_coulomb_nm_1"], float)
    assert np.all(np.isfinite(est)) and np.ptp(est) > 0           # learned during the run
    assert set(np.asarray(ld.data["adapt_status_1"]).tolist()) >= {0, 1}
    names = {e[3] for e in read_events(events_path_for(log))}
    assert "ADAPT_START" in names
    assert main(["replay", str(log), "--diff", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["differences"] == 0 and r["event_differences"] == 0 and r["cycles"] == 600


def test_ADP_005_the_drift_set_moves_the_plant_friction_as_specified():
    """wheel.beta2_drift / viscous_drift change the plant's beta2 and D linearly over the run (their
    fraction from t0 to the end, held per control period at its midpoint); without drift the plant
    has no drift arrays (the constant-friction step, unchanged); the `drift` set spreads both
    +-30 % end to end on top of the `wheel` set."""
    from rwdither.harness import montecarlo as mc
    from rwdither.harness.simulation import true_friction
    from rwdither.sim import kernels as K
    from rwdither.sim.vehicle import VehiclePlant
    base = config.load().with_overrides({"scenario": {"duration_s": 100.0}})
    assert VehiclePlant(base).drift is None
    cfg = base.with_overrides({"wheel": {"beta2_drift": 0.3, "viscous_drift": -0.2}})
    p = VehiclePlant(cfg)
    u = np.zeros((1, 4, 3))
    for _ in range(500):                       # 100 s in 0.2 s periods
        p.run_steps(10, 0.02, u)
    b2, d = true_friction(cfg, 99.9)           # the last period's midpoint
    assert p.wp[0, :, K.WP_B2] == pytest.approx(b2, rel=1e-12) and b2 == pytest.approx(0.014 * (1 + 0.3 * 0.999))
    assert p.wp[0, :, K.WP_D] == pytest.approx(d, rel=1e-12) and d == pytest.approx(0.009 * (1 - 0.2 * 0.999))
    sets, _ = mc.embedded_sets()
    drift = sets["drift"]
    assert {k: v.spec() for k, v in drift.items() if k not in sets["wheel"]} == {
        "wheel.beta2_drift": {"uniform": [-0.3, 0.3]}, "wheel.viscous_drift": {"uniform": [-0.3, 0.3]}}
    assert all(drift[k] == v for k, v in sets["wheel"].items())


@pytest.mark.parametrize("over, pattern", [
    ({"enabled": "yes"}, r"^compensation\.adaptive\.enabled: must be true or false, got 'yes'$"),
    ({"block_s": 0.1}, r"^compensation\.adaptive\.block_s: must be >= 0\.5, got 0\.1 \(range \[0\.5, 3600\]\)$"),
    ({"memory_s": 300}, r"^compensation\.adaptive\.memory_s: unknown key \(known: block_s, "),
    ({"on_fault": "panic"}, r"^compensation\.adaptive\.on_fault: must be one of hold, reset; got 'panic'$"),
    ({"coulomb_min_nm": 0.03}, r"^compensation\.adaptive\.coulomb_min_nm: must be <= coulomb_max_nm = 0\.028, "),
    ({"coulomb_max_nm": 0.01}, r"^compensation\.adaptive: compensation\.coulomb_nm = 0\.014 must be within "),
    ({"min_rate_rad_s": 0.1}, r"^compensation\.adaptive\.min_rate_rad_s: must be >= compensation\.window_rad_s"),
    ({"drift_sd_rel_per_hour": float("nan")}, r"^compensation\.adaptive\.drift_sd_rel_per_hour: must be finite"),
])
def test_ADP_006_config_errors_are_one_line_naming_the_field(over, pattern):
    raw = config.paper_mapping()
    raw["compensation"]["adaptive"].update({"enabled": True, **over})
    with pytest.raises(ConfigError, match=pattern) as e:
        config.from_mapping(raw)
    assert "\n" not in str(e.value)


def test_ADP_006_a_case_that_cannot_fly_the_estimator_is_refused_naming_the_case():
    raw = config.paper_mapping()
    raw["cases"]["adaptive"]["compensation"]["coulomb_nm"] = 0.0
    with pytest.raises(ConfigError,
                       match=r"^cases\.adaptive\.compensation\.adaptive\.enabled: needs compensation\.coulomb_nm > 0"):
        config.from_mapping(raw)
    assert config.load().compensation.adaptive.enabled is False        # the paper's own cases: off


def test_ADP_007_the_estimator_state_snapshots_restores_and_refuses_a_bad_one():
    """The estimator's state goes through snapshot/restore (JSON) exactly; a malformed one is one
    StateError naming its key; a state without it (a flight code without the estimator) restores to
    the configured values."""
    fmt = CFG.tach_format()
    a = FlightSoftware(FlightTables.from_config(CFG, attitude=False), 3)
    for k in range(400):
        t = DT * k
        w = 10.0 - 0.03 * t
        a.step(CycleInputs(t, [TachSample(t, *fmt.encode(w), k)] * 3, None, None, [0.1, 0.1, 0.1]))
    assert a.adapt_state[0].updates > 0
    snap = json.loads(json.dumps(a.snapshot()))
    b = FlightSoftware(FlightTables.from_config(CFG, attitude=False), 3)
    b.restore(snap)
    assert b.snapshot() == a.snapshot()
    bad = copy.deepcopy(snap)
    bad["adapt"][1][5] = 7
    with pytest.raises(StateError, match=r"'adapt\[1\]\.status': 7 is not an integer in 0\.\.3$"):
        b.restore(bad)
    bad["adapt"][1] = bad["adapt"][1][:3]
    with pytest.raises(StateError, match=r"'adapt\[1\]': not a list of 24 values"):
        b.restore(bad)
    del bad["adapt"]
    b.restore(bad)
    assert b.adapt_state[0].coulomb_nm == CFG.compensation.coulomb_nm and b.adapt_state[0].updates == 0


def test_ADP_008_the_montecarlo_table_has_the_estimates_and_their_errors(tmp_path):
    """Each run's row has the roll wheel's estimates at the crossing and at the end and their errors
    against the (drifting) truth; a case without the estimator has none (empty in the CSV); the table
    reads back."""
    from rwdither.harness import montecarlo as mc
    from rwdither.harness.simulation import ADAPT_METRICS
    cfg = config.load().with_overrides({"scenario": {"duration_s": 60.0}})
    raws = {c: mc.case_raw(cfg, c) for c in ("adaptive", "offset")}
    sets, _ = mc.embedded_sets()
    rows = mc.run_batch(mc.population(raws, sets["drift"], 2, 1))
    for r in rows:
        if r["case"] == "adaptive":
            assert all(math.isfinite(r[k]) for k in ADAPT_METRICS)
        else:
            assert not set(ADAPT_METRICS) & set(r)
    mc.write_table(rows, tmp_path / "t.csv")
    assert mc.read_table(tmp_path / "t.csv") == rows
    ad = [r for r in rows if r["case"] == "adaptive"]
    b2_end = ad[0]["wheel.beta2_nm"] * (1 + ad[0]["wheel.beta2_drift"] * 59.8 / 60.0)
    assert ad[0]["adapt_coulomb_err_final"] == pytest.approx(ad[0]["adapt_coulomb_nm_final"] / b2_end - 1, rel=1e-9)
    s = mc.summarize(rows, ["adaptive", "offset"])
    assert "adapt_abs_err" in s["adaptive"] and "adapt_abs_err" not in s["offset"]


_values = st.one_of(st.none(), st.booleans(), st.integers(-10, 10 ** 6), st.floats(allow_nan=True),
                    st.text(max_size=8), st.lists(st.floats(), max_size=3))
_keys = st.sampled_from(sorted(config.AdaptiveParams.__dataclass_fields__) + ["memory_s", "gain"])


@settings(max_examples=150, deadline=None)
@given(st.one_of(st.dictionaries(_keys, _values, max_size=6), _values))
def test_ADP_006_any_adaptive_section_loads_or_is_one_line(section):
    """Any value for compensation.adaptive (any mapping of its keys and others, any scalar) gives a
    config whose estimator bounds hold the configured values, or one ConfigError line naming it."""
    raw = config.paper_mapping()
    raw["cases"]["adaptive"]["compensation"]["adaptive"] = section
    try:
        cfg = config.from_mapping(raw).with_case("adaptive")
    except ConfigError as e:
        assert "\n" not in str(e) and "adaptive" in str(e) and len(str(e)) < 400
        return
    a, c = cfg.compensation.adaptive, cfg.compensation
    assert a.coulomb_min_nm <= a.coulomb_max_nm and a.viscous_min_nm_s_rad <= a.viscous_max_nm_s_rad
    if a.enabled:
        assert a.coulomb_min_nm <= c.coulomb_nm <= a.coulomb_max_nm and a.min_rate_rad_s >= c.window_rad_s
