"""Monte Carlo (harness.montecarlo, rwdither montecarlo) and the robust designer (harness.design,
rwdither design).

Short scenario throughout: 300 s with the roll wheel at 20 rpm, so it crosses zero at ~60 s.
  MC-001 per-run results are bit-identical with no cluster, one and two local Dask workers (same seed),
         however the runs are cut into tasks
  MC-002 run seeds depend on the seed and index only; --vary parses and refuses bad specs
  MC-003 CLI: JSON contract, table loadable as CSV with one row per run, figures
  DES-001 for a wheel with beta2 +50 % the designer, on a small budget, finds a design at least as good
          as the shipped one (and its offset follows the wheel)
  DES-002 --from-log identifies a coast-down's wheel and designs for it; the written config loads
"""
import csv
import json

import pytest
from rwdither.fsw import config as cfgmod
from rwdither.harness import design as dz
from rwdither.harness import montecarlo as mc
from rwdither.tools import cli

SHORT = {"scenario": {"duration_s": 300.0, "wheel_speed_rpm": [283.0, 20.0, 0.0]}}
SHORT_SET = ["--set", "scenario.duration_s=300", "--set", "scenario.wheel_speed_rpm=[283,20,0]"]


def _short(cfg=None):
    return (cfg or cfgmod.load()).with_overrides(SHORT)


def _specs(n=3, seed=11):
    cfg = _short()
    # every kind of dispersion and sensor noise (seeded per run); one case at 2 Hz: two batch groups
    disp = mc.resolve_dispersions(None, "full", ["controller.rate_hz=none", "sensors.tach_noise_rad_s=uniform:0,0.01"])
    raws = {c: mc.case_raw(cfg, c) for c in ("offset", "offset_dither")}
    raws["offset"]["controller"]["rate_hz"] = 2.0
    return mc.population(raws, disp, n, seed)


@pytest.mark.filterwarnings("ignore:Port 8787 is already in use")
def test_MC_001_bit_identical_with_no_cluster_one_and_two_workers():
    from distributed import Client, LocalCluster
    specs = _specs()
    ref = mc.execute(specs, batch=64)                 # no cluster, large tasks
    assert len(ref) == len(specs)
    assert len(mc.tasks(specs, 64)) == 2                # the two rates are two batches
    assert mc.execute(specs, batch=1) == ref          # no cluster, one run per task
    for workers in (1, 2):
        with LocalCluster(n_workers=workers, processes=True, threads_per_worker=1, host="127.0.0.1",
                          dashboard_address=None) as cluster, Client(cluster) as client:
            assert mc.n_workers_of(client) == workers
            assert client.scheduler.address.startswith("tcp://127.0.0.1:")
            rows = mc.execute(specs, client=client, batch=3)
        assert rows == ref, f"{workers} worker(s)"
    # the runs differ from one another (the dispersions and the noise are live)
    assert len({r["peak_roll_error_arcsec"] for r in ref}) == len(ref)


def test_MC_002_seeds_and_vary():
    assert mc.run_seed(5, 3) == mc.run_seed(5, 3) != mc.run_seed(5, 4) != mc.run_seed(6, 3)
    raw = _short().raw
    disp = mc.resolve_dispersions(None, "wheel")
    a = mc.draw(raw, disp, 5, 3)
    # adding a dispersion leaves the other draws alone
    more = mc.resolve_dispersions(None, "wheel", ["vehicle.mode_damping=uniform:0.001,0.01"])
    b = mc.draw(raw, more, 5, 3)
    assert {k: b[k] for k in a} == a and "vehicle.mode_damping" in b
    assert 0.014 * 0.8 <= a["wheel.beta2_nm"] <= 0.014 * 1.2
    p, d = mc.parse_vary("wheel.beta2_nm=scale:1.0,1.5")
    assert p == "wheel.beta2_nm" and d.kind == "scale" and d.args == (1.0, 1.5)
    assert mc.parse_vary("wheel.alpha=none") == ("wheel.alpha", None)
    assert "wheel.alpha" not in mc.resolve_dispersions(None, "wheel", ["wheel.alpha=none"])
    v = mc.draw(raw, {"scenario.wheel_speed_rpm[1]": mc.make_dispersion("scenario.wheel_speed_rpm[1]",
                                                                         {"relative": 0.1})}, 1, 0)
    ov = mc.overrides_for(raw, v)
    assert ov["scenario"]["wheel_speed_rpm"][0] == 283.0 and ov["scenario"]["wheel_speed_rpm"][1] != 20.0
    for bad in ("wheel.beta2_nm", "wheel.nope=relative:0.1", "wheel.beta2_nm=wobble:1",
                "wheel.beta2_nm=uniform:2,1", "nosection.x=relative:0.1"):
        with pytest.raises(cfgmod.ConfigError):
            mc.parse_vary(bad)


def test_MC_003_cli_json_table_and_figures(tmp_path, capsys):
    rc = cli.main(["montecarlo", "--n", "4", "--seed", "3", "--case", "uncompensated", "--case", "offset",
                   *SHORT_SET, "--vary", "wheel.beta2_nm=scale:1.0,1.5", "--workers", "0", "--out", str(tmp_path),
                   "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n"] == 4 and d["workers"] == 0 and d["sim_s_per_wall_s"] > 0
    assert set(d["cases"]) == {"uncompensated", "offset"}
    for c in d["cases"].values():
        for m in ("peak_roll_error_arcsec", "stuck_s"):
            s = c[m]
            assert set(s) == {"median", "p95", "max"}
            assert s["median"] <= s["p95"] <= s["max"]
    assert d["cases"]["offset"]["peak_roll_error_arcsec"]["median"] < \
        d["cases"]["uncompensated"]["peak_roll_error_arcsec"]["median"]
    with open(tmp_path / "montecarlo.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    assert {"case", "index", "seed", "wheel.beta2_nm", "peak_roll_error_arcsec", "stuck_s"} <= set(rows[0])
    b2 = [float(r["wheel.beta2_nm"]) for r in rows]
    assert all(0.014 <= v <= 0.021 for v in b2)
    # the same index draws the same wheel in both cases (common random numbers)
    by = {(r["case"], r["index"]): r["wheel.beta2_nm"] for r in rows}
    assert all(by[("offset", i)] == by[("uncompensated", i)] for i in ("0", "1", "2", "3"))
    assert max(abs(float(r["peak_roll_error_arcsec"]) - mc.read_table(tmp_path / "montecarlo.csv")[k]
                   ["peak_roll_error_arcsec"]) for k, r in enumerate(rows)) == 0.0
    for png in ("montecarlo_cdf.png", "montecarlo_params.png"):
        assert (tmp_path / png).stat().st_size > 5000


def test_DES_001_designer_follows_a_wheel_with_more_friction():
    from rwdither.tools.design import robust_compensation
    paper = cfgmod.load()
    shipped = paper.with_overrides({"compensation": robust_compensation()})
    worn = _short(shipped).with_overrides({"wheel": {"beta2_nm": 1.5 * paper.wheel.beta2_nm}})
    disp = mc.resolve_dispersions(None, "wheel")
    (own_peak, _), = dz.evaluate(worn, [dz.design_of(worn)], disp, n=6, seed=2)
    res = dz.design(worn, disp, n=6, trials=6, generation=3, seed=2, start=False, seeds=dz.KNOWN)
    assert res.start is None
    assert res.best.value <= own_peak["p95"]
    # the optimum moved with the wheel: the offset grew beyond the shipped one
    best_offset = dz.compensation_for(worn, res.best.design)["offset_nm"]
    assert best_offset > 1.2 * shipped.compensation.offset_nm


def test_DES_002_from_log_identifies_and_designs(tmp_path, capsys):
    log = tmp_path / "coast.log.csv"
    assert cli.main(["coastdown", "--set", "wheel.beta2_nm=0.020", "--set", "wheel.viscous_nm_s_rad=0.007",
                     "--rate", "20", "--duration", "40", "--no-sensitivity", "--out", str(tmp_path),
                     "--log", str(log)]) == 0
    capsys.readouterr()
    out = tmp_path / "designed.yaml"
    rc = cli.main(["design", "--from-log", str(log), "--n", "2", "--trials", "2", "--generation", "2",
                   *SHORT_SET, "--workers", "0", "--write-config", str(out), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["identified"]["beta2"] == pytest.approx(0.020, rel=0.03)
    assert d["identified"]["D"] == pytest.approx(0.007, rel=0.03)
    assert d["config_path"] == str(out) and d["objective"] == "p95"
    assert set(d["peak_roll_error_arcsec"]) == {"median", "p95", "max"}
    cfg = cfgmod.load(out)
    assert cfg.wheel.beta2_nm == pytest.approx(d["identified"]["beta2"])
    # the design is for the identified wheel: offset and feed-forwards scale with its beta2 and D
    assert cfg.compensation.offset_nm == pytest.approx(d["best"]["offset_x_beta2"] * cfg.wheel.beta2_nm)
    assert cfg.compensation.coulomb_nm == pytest.approx(cfg.wheel.beta2_nm)
    assert cfg.compensation.viscous_nm_s_rad == pytest.approx(cfg.wheel.viscous_nm_s_rad)
    assert cfg.with_case("offset_dither").compensation == cfg.compensation == cfg.with_case("robust").compensation
    # the bench config beside it names it (rwdither bench --emulated can OUT.bench.yaml flies it)
    from rwdither.harness.bench import load_bench
    assert load_bench(d["bench_config_path"])["flight"].compensation == cfg.compensation
