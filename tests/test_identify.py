"""Friction identification (analysis.identification) and ``rwdither identify``.

Synthetic truth: a Table 1 wheel (J 0.043 kg-m^2, D 0.009 N-m-s/rad, beta1 12200 (N-m-rad)^-1,
beta2 0.014 N-m, alpha 0.98 with w in rpm, sign-preserving Dahl) coasting from 30 rad/s with zero
motor torque for 60 s, simulated with RK4 at 0.25 ms (ten times finer than the identification's
2.5 ms), recorded at 100 Hz. Measurements: the 12-bit magnitude + sign tach of Table 1
(truncating, 1 LSB = 0.1534 rad/s) and a reaction-torque sensor with white Gaussian noise,
sigma 1 mN-m, numpy default_rng(seed 1993). Start values are deliberately wrong (beta1 8000,
beta2 0.020, D 0.006, alpha 0.9): the physics-based start must find its way.

Tolerances (ID-001): beta2 and D within 1 % (the requirement asks 5 %; measured error ~0.02 %),
beta1 within 3 % (measured ~0.2 %), alpha within 0.01; each also within 4 of its own 1-sigma
(the uncertainties are honest). Requirements:
  ID-001 identify recovers the parameters of a coast-down
  ID-002 the physics-based start (slide line fit, rest frequency) is close on its own
  ID-003 quantization-aware rate residuals (tach-only identification works)
  ID-005 parameters the data cannot see are kept fixed and said so
  ID-006 CLI: table, --json, --write-config, --plot, bad log -> exit 2
  ID-007 a zero-crossing flight-software log (cmd_torque_nm_N, dither command, torque_sensor_nm)
         is fitted with the torque the drive applied; a log without motor torque is refused
  ID-008 the drive electronics' dither is modelled from its logged command
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from flight import fsw_step  # noqa: I001
from rwdither.analysis import identification as ident
from rwdither.analysis.identification import IdentError, identify
from rwdither.fsw import config
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
from rwdither.ground.logs import read_log
from rwdither.sim.wheel import WheelBatch, equilibrium_friction_nm
from rwdither.tools import cli

SEED = 1993
TORQUE_NOISE_NM = 1e-3
RATE0_RAD_S = 30.0


def truth_params():
    base = config.load().wheel
    return dataclasses.replace(base, inertia_kg_m2=0.043, viscous_nm_s_rad=0.009,
                               beta1_per_nm_rad=12200.0, beta2_nm=0.014, alpha=0.98,
                               signum_rate_unit="rpm", friction_model="dahl",
                               motor_torque_limit_nm=0.5)


def start_params():
    return dataclasses.replace(truth_params(), beta1_per_nm_rad=8000.0, beta2_nm=0.020,
                               viscous_nm_s_rad=0.006, alpha=0.9)


def make_config():
    """The embedded config with the truth wheel, so the test does not drift with configs/."""
    t = truth_params()
    return config.load().with_overrides({"wheel": dataclasses.asdict(t),
                                         "tach": {"magnitude_bits": 12, "full_scale_rpm": 6000.0,
                                                  "quantization": "truncate"}})


@pytest.fixture(scope="module")
def coastdown():
    return synthetic_coastdown()


def synthetic_coastdown() -> dict:
    p = truth_params()
    tf = make_config().tach_format()
    b = WheelBatch(p, 1, RATE0_RAD_S, dt_s=2.5e-4)
    rec = b.run(60.0, 0.0, record_every_s=0.01)
    t = np.r_[0.0, rec["t_s"]]
    w = np.r_[RATE0_RAD_S, rec["rate_rad_s"][:, 0]]
    tr0 = equilibrium_friction_nm(RATE0_RAD_S, p) + p.viscous_nm_s_rad * RATE0_RAD_S
    tr = np.r_[tr0, rec["reaction_torque_nm"][:, 0]]
    rng = np.random.default_rng(SEED)
    tr_meas = tr + rng.normal(0.0, TORQUE_NOISE_NM, tr.size)
    enc = [tf.encode(float(x)) for x in w]
    counts = np.array([c for c, _ in enc])
    sign = np.array([s for _, s in enc])
    return {"t": t, "w": w, "tr": tr, "tr_meas": tr_meas, "counts": counts, "sign": sign, "tf": tf}


TRUE = {"beta1": 12200.0, "beta2": 0.014, "D": 0.009, "alpha": 0.98}


def rel_err(res, name):
    return abs(res.values[name] / TRUE[name] - 1.0)


@pytest.fixture(scope="module")
def full_fit(coastdown):
    c = coastdown
    return identify(c["t"], (c["counts"], c["sign"], c["tf"]), c["tr_meas"], None, start_params())


def test_ID_001_coastdown_recovers_all_four_parameters(full_fit):
    r = full_fit
    assert r.success
    assert set(r.fitted) == {"beta1", "beta2", "D", "alpha", "w0"}
    assert rel_err(r, "beta2") < 0.01 and rel_err(r, "D") < 0.01
    assert rel_err(r, "beta1") < 0.03
    assert abs(r.values["alpha"] - TRUE["alpha"]) < 0.01
    for n in ("beta1", "beta2", "D", "alpha"):
        assert r.sigmas[n] is not None and r.sigmas[n] > 0
        assert abs(r.values[n] - TRUE[n]) < 4.0 * r.sigmas[n], (n, r.values[n], r.sigmas[n])
    assert abs(r.values["w0"] - RATE0_RAD_S) < 4.0 * r.sigmas["w0"]
    # the residual is the sensor noise, no model error left
    assert r.rms_torque_residual_nm == pytest.approx(TORQUE_NOISE_NM, rel=0.05)
    assert r.covariance.shape == (5, 5) and np.allclose(r.covariance, r.covariance.T)
    p = r.params
    assert p.inertia_kg_m2 == 0.043                     # J from the config, never fitted
    assert p.beta2_nm == r.values["beta2"] and p.viscous_nm_s_rad == r.values["D"]
    assert r.notes == []


def test_ID_002_physics_based_start_is_close(coastdown):
    c = coastdown
    d = ident._prepare(c["t"], (c["counts"], c["sign"], c["tf"]), c["tr_meas"], None)
    notes: list[str] = []
    g, i_stop = ident.initial_guess(d, start_params(), notes)
    # slide line fit: beta2 and D within 1 %; rest frequency: beta1 within 10 %
    assert abs(g["beta2"] / TRUE["beta2"] - 1) < 0.01
    assert abs(g["D"] / TRUE["D"] - 1) < 0.01
    assert abs(g["beta1"] / TRUE["beta1"] - 1) < 0.10
    # the stop: analytic coast-down time to 1 LSB, J/D ln((w0 + b2/D)/(LSB + b2/D))
    J, D, b2, lsb = 0.043, 0.009, 0.014, c["tf"].lsb_rad_s
    t_lsb = J / D * np.log((RATE0_RAD_S + b2 / D) / (lsb + b2 / D))
    assert abs(c["t"][i_stop] - t_lsb) < 0.05


def test_ID_003_tach_only_identifies_slide_and_keeps_beta1_fixed(coastdown):
    c = coastdown
    r = identify(c["t"], (c["counts"], c["sign"], c["tf"]), None, None, start_params())
    assert rel_err(r, "beta2") < 0.01 and rel_err(r, "D") < 0.01
    assert r.sigmas["beta1"] is None and r.values["beta1"] == 8000.0
    assert any("beta1" in n and "no torque sensor" in n for n in r.notes)
    assert r.rms_torque_residual_nm is None


def test_ID_003_unquantized_rate_input(coastdown):
    c = coastdown
    r = identify(c["t"], c["w"], c["tr_meas"], np.zeros(c["t"].size), start_params(),
                 fit=("beta2", "D"))
    assert rel_err(r, "beta2") < 0.01 and rel_err(r, "D") < 0.01
    assert r.sigmas["beta1"] is None and r.sigmas["alpha"] is None
    assert "second differences" in r.rate_weighting


def test_ID_005_no_stop_keeps_alpha_and_beta1_fixed(coastdown):
    c = coastdown
    n = 1000                                           # first 10 s: still at 2-30 rad/s
    r = identify(c["t"][:n], (c["counts"][:n], c["sign"][:n], c["tf"]), c["tr_meas"][:n], None,
                 start_params())
    assert rel_err(r, "beta2") < 0.02 and rel_err(r, "D") < 0.01
    assert r.sigmas["alpha"] is None and r.values["alpha"] == 0.9
    assert r.sigmas["beta1"] is None
    assert any(n_.startswith("alpha: the data hold no stop") for n_ in r.notes)


def test_identify_rejects_unusable_input(coastdown):
    c = coastdown
    with pytest.raises(IdentError, match="at least 20 samples"):
        identify(c["t"][:5], c["w"][:5], None, None, start_params())
    with pytest.raises(IdentError, match="strictly increasing"):
        identify(c["t"][::-1], c["w"], None, None, start_params())
    with pytest.raises(IdentError, match="unknown parameter 'J'"):
        identify(c["t"], c["w"], None, None, start_params(), fit=("J",))
    with pytest.raises(IdentError, match="tach counts outside"):
        identify(c["t"], (c["counts"] + 5000, c["sign"], c["tf"]), None, None, start_params())


# --- ID-006 CLI ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def log_file(coastdown, tmp_path_factory):
    """A two-wheel log; wheel 2 holds the coast-down, wheel 1 is parked at rest."""
    c = coastdown
    p = tmp_path_factory.mktemp("ident") / "coastdown.csv"
    cols = ["t_s", "tach_counts_1", "tach_sign_1", "reaction_torque_nm_1",
            "tach_counts_2", "tach_sign_2", "reaction_torque_nm_2", "motor_torque_nm_2"]
    with TelemetryLogWriter(p, make_meta(make_config(), scenario="coast-down"), cols) as w:
        for k in range(c["t"].size):
            w.write({"t_s": float(c["t"][k]), "tach_counts_1": 0, "tach_sign_1": 0,
                     "reaction_torque_nm_1": 0.0, "tach_counts_2": int(c["counts"][k]),
                     "tach_sign_2": int(c["sign"][k]), "reaction_torque_nm_2": float(c["tr_meas"][k]),
                     "motor_torque_nm_2": 0.0})
    return p


def test_ID_006_cli_json_and_write_config(log_file, tmp_path, capsys):
    out_cfg = tmp_path / "identified.yaml"
    png = tmp_path / "resid.png"
    rc = cli.main(["identify", str(log_file), "--wheel", "2", "--json",
                   "--write-config", str(out_cfg), "--plot", str(png)])
    assert rc == 0
    j = json.loads(capsys.readouterr().out)
    for k in ("beta1", "beta2", "D", "alpha", "beta1_sigma", "beta2_sigma", "D_sigma", "alpha_sigma",
              "rms_torque_residual_nm"):
        assert k in j
    assert abs(j["beta2"] / 0.014 - 1) < 0.01 and abs(j["D"] / 0.009 - 1) < 0.01
    assert abs(j["beta1"] / 12200 - 1) < 0.03 and all(j[f"{n}_sigma"] > 0 for n in TRUE)
    assert j["config_source"] == "log metadata"
    cfg = config.load(out_cfg)                         # a complete, valid table
    assert cfg.wheel.beta2_nm == j["beta2"] and cfg.wheel.viscous_nm_s_rad == j["D"]
    assert cfg.wheel.beta1_per_nm_rad == j["beta1"] and cfg.wheel.alpha == j["alpha"]
    assert cfg.compensation.offset_nm == j["beta2"] and cfg.compensation.coulomb_nm == j["beta2"]
    assert cfg.compensation.viscous_nm_s_rad == j["D"]
    assert cfg.vehicle == make_config().vehicle        # the rest of the config is carried over
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ID_006_cli_fit_subset_and_table(log_file, tmp_path, capsys):
    cfg_path = tmp_path / "cfg.yaml"
    import yaml
    cfg_path.write_text(yaml.safe_dump(make_config().raw))
    rc = cli.main(["identify", str(log_file), "--wheel", "2", "--config", str(cfg_path),
                   "--fit", "beta2,D", "--json"])
    assert rc == 0
    j = json.loads(capsys.readouterr().out)
    assert j["beta1_sigma"] is None and j["alpha_sigma"] is None
    assert j["beta1"] == 12200.0 and j["config_source"] == str(cfg_path)
    assert abs(j["beta2"] / 0.014 - 1) < 0.01
    rc = cli.main(["identify", str(log_file), "--wheel", "2", "--fit", "beta2,D"])
    out = capsys.readouterr().out
    assert rc == 0 and "beta2" in out and "fixed" in out and "1-sigma" in out
    # a window that ends before the stop: no stop, alpha cannot be fitted and says so
    rc = cli.main(["identify", str(log_file), "--wheel", "2", "--window", ":10", "--json"])
    j = json.loads(capsys.readouterr().out)
    assert rc == 0 and j["alpha_sigma"] is None and any("alpha" in n for n in j["notes"])
    assert abs(j["D"] / 0.009 - 1) < 0.01


def test_ID_006_cli_plain_tach_csv(coastdown, tmp_path, capsys):
    c = coastdown
    p = tmp_path / "tach.csv"
    rows = ["t_s,tach_counts,tach_sign,torque_nm"]
    rows += [f"{float(t)!r},{n},{s},{float(q)!r}"
             for t, n, s, q in zip(c["t"], c["counts"], c["sign"], c["tr_meas"], strict=False)]
    p.write_text("\n".join(rows) + "\n")
    cfg_path = tmp_path / "cfg.yaml"
    import yaml
    cfg_path.write_text(yaml.safe_dump(make_config().raw))
    rc = cli.main(["identify", str(p), "--config", str(cfg_path), "--fit", "beta2,D", "--json"])
    j = json.loads(capsys.readouterr().out)
    assert rc == 0 and j["log_kind"] == "tach_csv" and abs(j["D"] / 0.009 - 1) < 0.01


@pytest.mark.parametrize("content,args,pattern", [
    ("# rwdither-log v1\n# meta: {}\nt_s,x\n0.0,1\n0.0,2\n", [], "t_s not increasing"),
    ("# rwdither-log v1\n# meta: {}\nt_s,x\n0.0,1\n0.1,2\n", [], "missing columns: need tach_counts"),
    ("# rwdither-log v1\n# meta: {oops}\n", [], "meta line is not valid JSON"),
    ("t_s,rate_rad_s\n0.0,1.0\n0.1,0.9\n", [], "at least 20 samples"),
    ("t_s,rate_rad_s\n0.0,1.0\n", ["--fit", "beta3"], "--fit 'beta3'"),
    ("t_s,rate_rad_s\n0.0,1.0\n", ["--window", "5"], "--window '5'"),
])
def test_ID_006_cli_bad_log_one_message_exit_2(tmp_path, capsys, content, args, pattern):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    rc = cli.main(["identify", str(p)] + args)
    err = capsys.readouterr().err
    assert rc == 2
    assert pattern in err and err.count("\n") == 1 and "Traceback" not in err


# --- ID-007 zero-crossing flight-software log -----------------------------------------------------
#
# Synthetic truth: the Table 1 wheel above on a fixed base, flown by the flight code itself
# (fsw.app.FlightSoftware, one wheel, case offset_dither: viscous and coulomb feed-forward, offset
# C1 and the drive electronics' dither inside the one-LSB window) at 5 Hz, under a torque request
# ramp of -0.5 mN-m/s from 3 rad/s: the wheel is driven through zero rate at ~23 s and on to
# about -18 rad/s in 60 s. The plant is sim.wheel.WheelModel (RK4 at 0.25 ms, ten times finer than
# the identification's 2.5 ms), and it applies each command as a drive does: the limited setpoint
# plus dither_amp sin(dither_freq (t - dither_t0)) while the dither is enabled. Measurements,
# numpy default_rng(seed 2024): the 12-bit truncating tach (1 LSB = 0.1534 rad/s) of the true
# rate plus white noise, sigma 0.01 rad/s; the reaction-torque sensor with white noise, sigma
# 1 mN-m, sampled at each cycle before its command acts. The records are written with
# TelemetryLogWriter in the flight log format (record_columns(1)), as `rwdither bench --log` does.
#
# What 300 records at 5 Hz allow: the slide on both sides of zero pins beta2 and D (measured:
# beta2 +0.30 % with 1-sigma 0.45 %, D -0.04 % with 1-sigma 0.23 %); the tolerance is 2 % (the
# requirement asks 5 %) and 4 of the fit's own 1-sigma. beta1 and alpha are not fitted: the
# compensated wheel never rests, and the rest oscillation (~1.2 Hz) is poorly sampled at 5 Hz.

ZC_SEED = 2024
ZC_RATE0_RAD_S = 3.0
ZC_RAMP_NM_S = -5e-4
ZC_DURATION_S = 60.0
ZC_TACH_NOISE_RAD_S = 0.01


def write_zero_crossing_log(path) -> dict:
    from rwdither.fsw.app import FlightSoftware, FlightTables, record_columns
    from rwdither.fsw.interfaces import TachSample, TorqueSample
    from rwdither.sim.wheel import WheelModel

    cfg = make_config().with_case("offset_dither")
    p = truth_params()
    tf = cfg.tach_format()
    fs = FlightSoftware(FlightTables.from_config(cfg, attitude=False), 1)
    wm = WheelModel(p, ZC_RATE0_RAD_S, dt_s=2.5e-4)
    rng = np.random.default_rng(ZC_SEED)
    period = 1.0 / cfg.controller.rate_hz
    tr = equilibrium_friction_nm(ZC_RATE0_RAD_S, p) + p.viscous_nm_s_rad * ZC_RATE0_RAD_S
    dither_cycles = 0
    with TelemetryLogWriter(path, make_meta(cfg, kind="bench"), record_columns(1)) as w:
        for k in range(int(round(ZC_DURATION_S / period))):
            t = k * period
            counts, sign = tf.encode(wm.rate_rad_s + float(rng.normal(0.0, ZC_TACH_NOISE_RAD_S)))
            tq = TorqueSample(t, tr + float(rng.normal(0.0, TORQUE_NOISE_NM)), k)
            cmds, rec = fsw_step(fs, t, [TachSample(t, counts, sign, k)], None, tq,
                                request_nm=[ZC_RAMP_NM_S * t])
            w.write(rec)
            c = cmds[0]
            on = c.enable and c.dither_enabled
            dither_cycles += bool(on)
            wm.advance(period, c.torque_nm if c.enable else 0.0,
                       c.dither_amplitude_nm if on else 0.0, c.dither_freq_rad_s if on else 0.0,
                       c.dither_t0_s if on else 0.0)
            tr = wm.reaction_torque_nm
    return {"final_rate_rad_s": wm.rate_rad_s, "dither_cycles": dither_cycles, "config": cfg}


@pytest.fixture(scope="module")
def zero_crossing_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("zc") / "zero_crossing.log.csv"
    info = write_zero_crossing_log(p)
    return p, info


def test_ID_007_zero_crossing_flight_log_recovers_beta2_and_D(zero_crossing_log, capsys):
    path, info = zero_crossing_log
    # the record really crosses zero, under a commanded electronics dither
    assert ZC_RATE0_RAD_S > 0 > info["final_rate_rad_s"] + 5.0
    assert info["dither_cycles"] >= 2
    rc = cli.main(["identify", str(path), "--fit", "beta2,D", "--json"])
    j = json.loads(capsys.readouterr().out)
    assert rc == 0
    cols = j["columns"]
    assert cols["motor"] == "cmd_torque_nm_0" and cols["torque"] == "torque_sensor_nm"
    assert cols["dither"] == ["dither_amp_nm_0", "dither_freq_rad_s_0", "dither_t0_s_0"]
    for n in ("beta2", "D"):
        assert abs(j[n] / TRUE[n] - 1) < 0.02, (n, j[n])
        assert 0 < j[f"{n}_sigma"] and abs(j[n] - TRUE[n]) < 4.0 * j[f"{n}_sigma"], (n, j[n], j[f"{n}_sigma"])
    assert j["beta1_sigma"] is None and j["alpha_sigma"] is None
    # the residual is the sensor noise: the applied torque (setpoint + dither) is modelled right
    assert j["rms_torque_residual_nm"] == pytest.approx(TORQUE_NOISE_NM, rel=0.15)


def test_ID_007_zero_crossing_needs_the_logged_torque(zero_crossing_log):
    """The same record fitted as if the wheel coasted (zero motor torque) is far off: the
    flight-log path is what makes the fit right."""
    path, info = zero_crossing_log
    d = read_log(path)
    tf = info["config"].tach_format()
    r = identify(d["t_s"], (d["tach_counts_0"], d["tach_sign_0"], tf), d["torque_sensor_nm"], None,
                 start_params(), fit=("beta2", "D"))
    assert abs(r.values["D"] / TRUE["D"] - 1) > 0.2 or abs(r.values["beta2"] / TRUE["beta2"] - 1) > 0.2


def _write(path, cols, rows, meta=None):
    with TelemetryLogWriter(path, meta if meta is not None else {}, cols) as w:
        for r in rows:
            w.write(dict(zip(cols, r, strict=False)))


def test_ID_007_log_without_motor_torque_is_refused(tmp_path, capsys):
    # a project log with tach (and even reaction torque) of wheel 1 but no motor torque: refused,
    # never fitted as a coast-down
    p = tmp_path / "no_motor.log.csv"
    _write(p, ["t_s", "tach_counts_1", "tach_sign_1", "reaction_torque_nm_1"],
           [(0.2 * k, 20, 0, 0.02) for k in range(50)])
    rc = cli.main(["identify", str(p), "--wheel", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "motor_torque_nm_1" in err and err.count("\n") == 1 and "Traceback" not in err


def test_ID_007_flight_log_refusals(zero_crossing_log, tmp_path, capsys):
    from rwdither.fsw.app import record_columns
    path, _ = zero_crossing_log
    d = read_log(path)
    # a flight record without its dither command columns: refused, the column named
    cols = [c for c in d.columns if c != "dither_t0_s_0"]
    p = tmp_path / "no_dither_t0.log.csv"
    _write(p, cols, [tuple(d[c][k].item() for c in cols) for k in range(40)], d.meta)
    rc = cli.main(["identify", str(p)])
    err = capsys.readouterr().err
    assert rc == 2 and "dither_t0_s_0" in err and err.count("\n") == 1
    # three wheels and no --wheel: refused, asks for one
    p3 = tmp_path / "three.log.csv"
    c3 = record_columns(3)
    _write(p3, c3, [tuple(0.2 * k if c == "t_s" else 0 for c in c3) for k in range(30)], d.meta)
    rc = cli.main(["identify", str(p3)])
    err = capsys.readouterr().err
    assert rc == 2 and "--wheel N" in err and err.count("\n") == 1
    # a record whose tach sample is missing (status TIMEOUT, counts -1): refused, line named
    p4 = tmp_path / "tach_gap.log.csv"
    rows = [tuple(d[c][k].item() for c in d.columns) for k in range(40)]
    i_st, i_ct = d.columns.index("tach_status_0"), d.columns.index("tach_counts_0")
    r = list(rows[25])
    r[i_st], r[i_ct] = 2, -1
    rows[25] = tuple(r)
    _write(p4, d.columns, rows, d.meta)
    rc = cli.main(["identify", str(p4)])
    err = capsys.readouterr().err
    assert rc == 2 and f"{p4}:29:" in err and "tach_status_0 = 2" in err


def test_ID_008_electronics_dither_is_modelled_from_the_command():
    """A 5 Hz record cannot sample a 22 rad/s dither (above its 15.7 rad/s Nyquist rate), but it
    carries the command (amplitude, frequency, t0), and identify evaluates the dither inside its
    integration. Truth: the wheel above under a -0.5 mN-m/s ramp from 3 rad/s with the dither
    (C2 = beta2, 22 rad/s) on throughout, so it lingers near zero rate for most of the 60 s;
    12-bit tach with 0.01 rad/s noise and 1 mN-m torque noise, default_rng(seed 2024).
    With the dither: beta2 and D within 5 % and 4 sigma (measured ~1 %, within 1 sigma here: the
    slow, dithered crossing gives a small rate span), torque residual at the noise level. The same
    data fitted without it: the residual is ten times the noise."""
    p = truth_params()
    tf = make_config().tach_format()
    from rwdither.sim.wheel import WheelModel
    wm = WheelModel(p, ZC_RATE0_RAD_S, dt_s=2.5e-4)
    rng = np.random.default_rng(ZC_SEED)
    period, n = 0.2, 300
    t = np.arange(n) * period
    cmd = ZC_RAMP_NM_S * t
    amp, freq, t0 = np.full(n, 0.014), np.full(n, 22.0), np.full(n, 0.37)
    counts, sign, tr = np.empty(n, int), np.empty(n, int), np.empty(n)
    tr_k = equilibrium_friction_nm(ZC_RATE0_RAD_S, p) + p.viscous_nm_s_rad * ZC_RATE0_RAD_S
    for k in range(n):
        counts[k], sign[k] = tf.encode(wm.rate_rad_s + float(rng.normal(0.0, ZC_TACH_NOISE_RAD_S)))
        tr[k] = tr_k + rng.normal(0.0, TORQUE_NOISE_NM)
        wm.advance(period, cmd[k], amp[k], freq[k], t0[k])
        tr_k = wm.reaction_torque_nm
    # the torque sensor samples before each cycle's command: the previous command and its dither
    tm_at = np.r_[np.nan, cmd[:-1] + amp[:-1] * np.sin(freq[:-1] * (t[1:] - t0[:-1]))]
    r = identify(t, (counts, sign, tf), tr, cmd, p, fit=("beta2", "D"), dither=(amp, freq, t0),
                 motor_torque_at_sample_nm=tm_at)
    for name in ("beta2", "D"):
        assert rel_err(r, name) < 0.05, (name, r.values[name])
        assert abs(r.values[name] - TRUE[name]) < 4.0 * r.sigmas[name]
    assert r.rms_torque_residual_nm == pytest.approx(TORQUE_NOISE_NM, rel=0.15)
    blind = identify(t, (counts, sign, tf), tr, cmd, p, fit=("beta2", "D"))
    assert blind.rms_torque_residual_nm > 5.0 * TORQUE_NOISE_NM


# --- ID-009 honest uncertainties: coverage over seeds, both alpha conventions ----------------------
#
# Truth: the Table 1 wheel with alpha 0.98 (w in rpm; tanh width 2.1 mrad/s) and with alpha 0.88
# (w in rad/s; width 0.12 rad/s, which the rpm convention cannot hold: alpha would be -0.15),
# coasting from 30 rad/s for 30 s, both simulated in one WheelBatch at 0.25 ms and recorded at
# 100 Hz; the 12-bit tach; a torque sensor with white noise sigma 1 mN-m, numpy default_rng(seed)
# for seeds 0..199. Every fit starts from the embedded config (rpm convention). The fit's RK4 step
# is one 10 ms step per sample (dt_max_s = 0.01): against the default 2.5 ms it moves each
# parameter by less than 0.01 of its 1-sigma and makes the fits four times faster.
# Requirement: each stated 68 % interval holds the truth in 60-76 % of the seeds and each 95 %
# interval in 90-99 %, per parameter and convention; a parameter the fit did not determine
# (no interval) counts as a miss.
# Why 200 seeds (the requirement asks at least 50): a coverage counted over N seeds scatters by
# sqrt(p (1 - p) / N), 6.5 % at N = 50 for p = 0.68, as wide as the 60-76 % window's half-width,
# so 50 seeds fail a calibrated interval often (seeds 0-49 give D 80 %, with intervals that hold
# the truth in 70 % of 450 seeds); at N = 200 the scatter is 3.3 %. The fits run on two processes.

COVERAGE_SEEDS = 200
COVERAGE_DURATION_S = 30.0
COVERAGE_TRUTH = {"rpm": 0.98, "rad_s": 0.88}
ALL = ("beta1", "beta2", "D", "alpha")


def _coverage_record():
    base = truth_params()
    plist = [dataclasses.replace(base, alpha=a, signum_rate_unit=u) for u, a in COVERAGE_TRUTH.items()]
    b = WheelBatch(plist, None, RATE0_RAD_S, dt_s=2.5e-4)
    return plist, b.run(COVERAGE_DURATION_S, 0.0, record_every_s=0.01)


def _coverage_z(seeds) -> dict:
    """|fit - truth| / stated 1-sigma per seed, parameter and convention."""
    plist, rec = _coverage_record()
    tf = make_config().tach_format()
    start = config.load().wheel
    out = {}
    for i, (unit, alpha) in enumerate(COVERAGE_TRUTH.items()):
        p = plist[i]
        t = np.r_[0.0, rec["t_s"]]
        w = np.r_[RATE0_RAD_S, rec["rate_rad_s"][:, i]]
        tr = np.r_[equilibrium_friction_nm(RATE0_RAD_S, p) + p.viscous_nm_s_rad * RATE0_RAD_S,
                   rec["reaction_torque_nm"][:, i]]
        enc = [tf.encode(float(x)) for x in w]
        counts, sign = np.array([c for c, _ in enc]), np.array([s for _, s in enc])
        truth = {"beta1": p.beta1_per_nm_rad, "beta2": p.beta2_nm, "D": p.viscous_nm_s_rad, "alpha": alpha}
        z = []
        for seed in seeds:
            rng = np.random.default_rng(seed)
            r = identify(t, (counts, sign, tf), tr + rng.normal(0.0, TORQUE_NOISE_NM, tr.size), None,
                         start, dt_max_s=0.01)
            assert r.alpha_unit == unit
            z.append([abs(r.values[n] - truth[n]) / r.sigmas[n] if r.sigmas[n] else np.inf for n in ALL])
        out[unit] = z
    return out


def _coverage_fits_computed() -> dict:
    import multiprocessing as mp
    import sys
    from concurrent.futures import ProcessPoolExecutor

    seeds = list(range(COVERAGE_SEEDS))
    shares = [seeds[0::2], seeds[1::2]]
    if sys.platform.startswith("linux"):
        with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as ex:
            parts = list(ex.map(_coverage_z, shares))
    else:
        parts = [_coverage_z(s) for s in shares]
    return {u: np.array(parts[0][u] + parts[1][u]) for u in COVERAGE_TRUTH}


@pytest.fixture(scope="module")
def coverage_fits(tmp_path_factory):
    """The coverage fits (two minutes of CPU), computed once per test session: the pytest-xdist
    workers that run this module's tests share them through a file in their common temporary root
    (the first computes them under a lock, the others wait for it and read them)."""
    import fcntl
    import os
    import pickle
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base     # this session's own root
    path = root / "id_coverage_fits.pkl"
    with open(root / "id_coverage_fits.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if path.exists():
                return pickle.loads(path.read_bytes())
            fits = _coverage_fits_computed()
            path.write_bytes(pickle.dumps(fits))
            return fits
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _coverage(z):
    return np.mean(z <= 1.0, axis=0), np.mean(z <= 1.96, axis=0)


@pytest.mark.parametrize("unit", list(COVERAGE_TRUTH))
def test_ID_009_stated_intervals_cover_the_truth(coverage_fits, unit):
    """beta1, beta2, D, alpha: 68 % and 95 % intervals (the 1-sigma of a fit with a torque sensor
    and a tach comes from the linearized parametric bootstrap, analysis.identification._bootstrap_cov)."""
    c68, c95 = _coverage(coverage_fits[unit])
    report = {n: (float(a), float(b)) for n, a, b in zip(ALL, c68, c95, strict=False)}
    assert coverage_fits[unit].shape == (COVERAGE_SEEDS, len(ALL))
    for j, n in enumerate(ALL):
        assert 0.60 <= c68[j] <= 0.76, (n, report)
        assert 0.90 <= c95[j] <= 0.99, (n, report)


def test_ID_009_bootstrap_intervals_are_deterministic():
    """The bootstrap draws from a fixed seed: the same record gives the same 1-sigmas, bit for bit
    (replay and identify must not depend on when they run)."""
    assert _coverage_z([7]) == _coverage_z([7])


# --- ID-010 refusals: data that cannot support the fit exit 2 and write no config -----------------

def _csv(path, t, counts, sign, torque=None, bom=False):
    head = "t_s,tach_counts,tach_sign" + (",torque_nm" if torque is not None else "")
    rows = [head] + [f"{float(a)!r},{int(n)},{int(s)}" + (f",{float(torque[k])!r}" if torque is not None else "")
                     for k, (a, n, s) in enumerate(zip(t, counts, sign, strict=False))]
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + ("\n".join(rows) + "\n").encode())
    return path


def _cfg_file(tmp_path):
    import yaml
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(make_config().raw))
    return p


def test_ID_010_wheel_at_rest_is_refused(tmp_path, capsys):
    n = 600
    rng = np.random.default_rng(5)
    p = _csv(tmp_path / "rest.csv", np.arange(n) * 0.01, np.zeros(n, int), np.zeros(n, int),
             rng.normal(0.0, TORQUE_NOISE_NM, n))
    out = tmp_path / "out.yaml"
    rc = cli.main(["identify", str(p), "--write-config", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "never slides" in err and str(p) in err and err.count("\n") == 1
    assert not out.exists()


def test_ID_010_rate_span_too_small_for_D_is_refused():
    """A wheel held at 10 rad/s (motor torque balancing its friction): beta2 and D cannot be told
    apart, as in a dither sweep; --fit beta2 alone is fine."""
    p = truth_params()
    n = 500
    t = np.arange(n) * 0.2
    w = np.full(n, 10.0)
    tm = np.full(n, equilibrium_friction_nm(10.0, p) + p.viscous_nm_s_rad * 10.0)
    tr = np.random.default_rng(6).normal(0.0, TORQUE_NOISE_NM, n)
    with pytest.raises(IdentError, match="D cannot be told from beta2"):
        identify(t, w, tr, tm, p, fit=("beta2", "D"))


def test_ID_010_driven_crossing_refuses_alpha(zero_crossing_log, tmp_path, capsys):
    path, _ = zero_crossing_log
    out = tmp_path / "out.yaml"
    rc = cli.main(["identify", str(path), "--write-config", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "motor drives the wheel through zero" in err and "--fit beta2,D" in err
    assert not out.exists()


@pytest.mark.parametrize("gain,pattern", [(-1.0, "sign is reversed"), (2.0, "its scale"), (10.0, "its scale"),
                                          (0.1, "its scale")])
def test_ID_010_torque_sensor_sign_and_scale_checked(coastdown, gain, pattern):
    """The bench's check (analysis.calibration), on the log: the gain measured is the one built in,
    and the message names the key to fix."""
    c = coastdown
    with pytest.raises(IdentError, match=pattern) as e:
        identify(c["t"], (c["counts"], c["sign"], c["tf"]), gain * c["tr_meas"], None, start_params())
    assert "torque_sensor.scale" in str(e.value)
    assert float(str(e.value).split(" reads ")[1].split(" ")[0]) == pytest.approx(gain, rel=0.02)
    d = ident._prepare(c["t"], (c["counts"], c["sign"], c["tf"]), c["tr_meas"], None)
    assert ident.check_torque_sensor(d, start_params()) == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize("gain", [-1.0, 10.0])
def test_ID_010_cli_refuses_reversed_or_10x_sensor(coastdown, tmp_path, capsys, gain):
    c = coastdown
    p = _csv(tmp_path / "coast.csv", c["t"], c["counts"], c["sign"], gain * c["tr_meas"])
    out = tmp_path / "out.yaml"
    rc = cli.main(["identify", str(p), "--config", str(_cfg_file(tmp_path)), "--fit", "beta2,D",
                   "--write-config", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "torque_sensor.scale" in err and str(p) in err
    assert not out.exists()


def test_ID_010_replay_of_imported_data_is_refused(zero_crossing_log, tmp_path, capsys):
    path, _ = zero_crossing_log
    d = read_log(path)
    p = tmp_path / "tach.replay.log.csv"
    _write(p, d.columns, [tuple(d[c][k].item() for c in d.columns) for k in range(60)],
           dict(d.meta, kind="tach_csv_replay", source="tach.csv"))
    rc = cli.main(["identify", str(p), "--fit", "beta2,D"])
    err = capsys.readouterr().err
    assert rc == 2 and "never applied" in err and f"{p}:2:" in err


def test_ID_011_bom_help_and_table(coastdown, tmp_path, capsys):
    c = coastdown
    p = _csv(tmp_path / "bom.csv", c["t"], c["counts"], c["sign"], c["tr_meas"], bom=True)
    rc = cli.main(["identify", str(p), "--config", str(_cfg_file(tmp_path)), "--fit", "beta2,D"])
    out = capsys.readouterr().out
    assert rc == 0
    row = next(line for line in out.splitlines() if line.startswith("beta2 "))
    # columns are separated: value, 1-sigma, relative, start
    assert len(row.split()) >= 6 and row.split()[4] == "%"
    assert "alpha_rpm" in out
    with pytest.raises(SystemExit):
        cli.main(["identify", "--help"])
    h = capsys.readouterr().out
    assert "TACH_CSV_DOC" not in h and "Plain tach CSV" in h and "T_r = -J dw/dt" in h


def test_ID_011_write_config_decays_like_the_data(tmp_path, capsys):
    """A wheel with alpha 0.88 in rad/s, fitted from the embedded (rpm) config: alpha comes back in
    rad/s, the written config says so, and its coast-down rings down like the data's (the reaction
    torque of the two simulations agrees within 1 mN-m throughout, where the 0.98 rpm value kept
    before misses it by more than 5 mN-m)."""
    p = dataclasses.replace(truth_params(), alpha=0.88, signum_rate_unit="rad_s")
    tf = make_config().tach_format()

    def coast(par):
        b = WheelBatch(par, 1, RATE0_RAD_S, dt_s=2.5e-4)
        rec = b.run(40.0, 0.0, record_every_s=0.01)
        return rec["t_s"], rec["rate_rad_s"][:, 0], rec["reaction_torque_nm"][:, 0]

    t, w, tr = coast(p)
    enc = [tf.encode(float(x)) for x in w]
    rng = np.random.default_rng(SEED)
    csv = _csv(tmp_path / "coast.csv", t, [a for a, _ in enc], [b for _, b in enc],
               tr + rng.normal(0.0, TORQUE_NOISE_NM, t.size))
    out = tmp_path / "identified.yaml"
    rc = cli.main(["identify", str(csv), "--write-config", str(out), "--json"])
    j = json.loads(capsys.readouterr().out)
    assert rc == 0 and j["alpha_unit"] == "rad_s" and abs(j["alpha"] - 0.88) < 4 * j["alpha_sigma"]
    assert any("alpha given with w in rad_s" in n for n in j["notes"])
    wheel = config.load(out).wheel
    assert wheel.signum_rate_unit == "rad_s" and wheel.alpha == j["alpha"]
    _, _, tr_w = coast(wheel)
    assert np.max(np.abs(tr_w - tr)) < 1e-3
    # what the rpm convention kept before (0.98, an 8.4 s ring-down) is far off
    _, _, tr_kept = coast(dataclasses.replace(wheel, alpha=0.98, signum_rate_unit="rpm"))
    assert np.max(np.abs(tr_kept - tr)) > 5e-3
