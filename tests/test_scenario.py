"""End to end: the flight code flies a short version of the paper's crossing (Figs. 5-7)."""
import json

import pytest
from rwdither.fsw import config
from rwdither.harness.simulation import run

SHORT = {"scenario": {"duration_s": 300.0, "wheel_speed_rpm": [283.0, 20.0, 0.0]}}
CASES = ["uncompensated", "offset", "offset_dither", "offset_dither_fsw"]


@pytest.fixture(scope="module")
def results():
    c = config.load()
    return dict(zip(CASES, run([c.with_case(k).with_overrides(SHORT) for k in CASES]), strict=False))


def test_E2E_001_uncompensated_wheel_sticks_about_30_s(results):
    m = results["uncompensated"].metrics
    assert m["crossed"]
    # paper Fig. 5: stuck ~30 s; tolerance +/- 10 s (the paper's controller gains are not given)
    assert 20.0 <= m["stuck_s"] <= 40.0
    assert m["peak_roll_error_arcsec"] > 36.0       # violates the paper's 0.01 deg allocation


def test_E2E_002_compensation_improves_by_an_order_of_magnitude(results):
    unc = results["uncompensated"].metrics["peak_roll_error_arcsec"]
    for k in ("offset", "offset_dither", "offset_dither_fsw"):
        m = results[k].metrics
        assert m["crossed"], k
        assert m["peak_roll_error_arcsec"] < unc / 10.0, k
        assert m["stuck_s"] < 5.0, k


def test_E2E_003_dither_never_sticks_longer_than_offset_alone(results):
    assert results["offset_dither"].metrics["stuck_s"] <= results["offset"].metrics["stuck_s"]


def test_E2E_004_commands_never_exceed_the_flight_limit(results):
    for r in results.values():
        assert abs(r.cmd_torque_nm).max() <= r.config.controller.torque_limit_nm


def test_E2E_005_sim_cli_json_contract(tmp_path, capsys):
    from rwdither.tools.cli import main
    rc = main(["sim", "--set", "scenario.duration_s=300", "--set", "scenario.wheel_speed_rpm=[283,20,0]",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    # the paper's cases, the designed one (configs/robust.yaml) and it learning beta2 and D in flight
    assert set(d["cases"]) == set(CASES) | {"robust", "adaptive"}
    assert d["cases"]["robust"]["peak_roll_error_arcsec"] < d["cases"]["offset_dither"]["peak_roll_error_arcsec"]
    for v in d["cases"].values():
        assert set(v) >= {"peak_roll_error_arcsec", "stuck_s", "crossing_t_s"}
    assert set(d["ratios"]) == {"uncompensated_over_offset", "uncompensated_over_offset_dither",
                                "offset_over_offset_dither"}
    assert d["ratios"]["uncompensated_over_offset_dither"] > 10
    for f in d["figures"] + d["logs"]:
        assert (tmp_path / f.split("/")[-1]).stat().st_size > 1000


def test_E2E_006_full_paper_scenario_against_fig5_and_the_orbit():
    """The default main job's scenario (1,500 s, 200 rpm yaw and roll), all four cases in one batch.

    - uncompensated stuck time: Fig. 5's ~30 s within 10 % (read off the figure);
    - uncompensated peak: the paper's 61 arcsec is reproduced within -10 %..+50 % by the default PID;
      the +39 % is the integrator's wind-up (docs/physics.md, "Fig. 5's peak and the integrator"),
      and the PD variant of the same loop lands within 15 % of 61;
    - crossings (when the roll wheel reaches zero, analysis.metrics.zero_crossing), every case: at 1/8
      orbit, pi/4 / w0 = 741.6 s (the analytic time at which the inertially fixed momentum has turned
      the roll wheel's share to zero), within 5 s: the offset pushes a compensated wheel through up to
      ~4 s early, the uncompensated one sticks on reaching it;
    - offset and dither improve on uncompensated by more than 10x (the paper: 17x and 34x).
    """
    import math
    c = config.load()
    names = CASES + ["pd_uncompensated"]
    cfgs = [c.with_case(k) for k in CASES] + [
        c.with_case("uncompensated").with_overrides({"controller": {"integral_time_s": 1e5}})]
    m = {k: r.metrics for k, r in zip(names, run(cfgs), strict=False)}
    assert m["uncompensated"]["stuck_s"] == pytest.approx(30.0, rel=0.10)
    assert 0.9 * 61.0 <= m["uncompensated"]["peak_roll_error_arcsec"] <= 1.5 * 61.0
    assert m["pd_uncompensated"]["peak_roll_error_arcsec"] == pytest.approx(61.0, rel=0.15)
    t_cross = (math.pi / 4) / c.vehicle.orbit_rate_rad_s
    for k in CASES:
        assert m[k]["crossing_t_s"] == pytest.approx(t_cross, abs=5.0), k
    for k in ("offset", "offset_dither", "offset_dither_fsw"):
        assert m["uncompensated"]["peak_roll_error_arcsec"] > 10.0 * m[k]["peak_roll_error_arcsec"], k
