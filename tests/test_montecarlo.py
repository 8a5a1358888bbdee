"""Monte Carlo (harness.montecarlo, rwdither montecarlo) and the robust designer (harness.design,
rwdither design).

Short scenario throughout: 300 s with the roll wheel at 20 rpm, so it crosses zero at ~60 s.
  MC-001 per-run results are bit-identical with no cluster, one and two local Dask workers (same seed),
         however the runs are cut into tasks
  MC-002 run seeds depend on the seed and index only; --vary parses and refuses bad specs
  MC-003 CLI: JSON contract, table loadable as CSV with one row per run, figures
  MC-004 a --vary spec the population cannot draw from (a scalar indexed, an index out of range, text
         for a number, a range too wide for a float, a number kind on a text or integer field) is
         refused with one line and exit 2 before any cluster starts
  MC-005 every run's drawn config is validated in this process before any cluster starts: a draw
         outside a field's range is one line naming the run, its draws and the field
  MC-006 --scheduler: a malformed address is one line before anything is drawn; an address where no
         Dask scheduler answers (refused, silent, a stranger) is one line too
  MC-007 a binary or undecodable config file, or a bad montecarlo: section, is one line naming the file
  MC-008 (hypothesis) parse_vary on any text and on generated specs: a Dispersion whose draws are
         numbers or valid choices, or one ConfigError line; the population's check never raises otherwise
  DES-001 for a wheel with beta2 +50 % the designer, on a small budget, finds a design at least as good
          as the shipped one (and its offset follows the wheel)
  DES-002 --from-log identifies a coast-down's wheel and designs for it; the written config loads
"""
import csv
import json
import socket
import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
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


# ------------------------------------------------------------------------------------------------
# MC-004 .. MC-008: inputs refused before a cluster starts
# ------------------------------------------------------------------------------------------------

class ClusterStarted(AssertionError):
    pass


@pytest.fixture
def no_cluster(monkeypatch, tmp_path):
    """Fail the test if the command gets as far as starting (or joining) a cluster or flying a run
    (in a temporary directory: the default --out is never made here)."""
    monkeypatch.chdir(tmp_path)
    def refuse(*a, **k):
        raise ClusterStarted("a cluster was started or a run flown before the input was refused")
    monkeypatch.setattr(mc.LocalDask, "__enter__", refuse)
    monkeypatch.setattr(mc, "run_batch", refuse)


def refused_one_line(capsys, argv: list[str], *needles: str) -> str:
    rc = cli.main(["montecarlo", "--n", "3", "--workers", "2", "--no-plots", *argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rwdither montecarlo: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("spec, needle", [
    ("wheel.beta2_nm[0]=relative:0.1", "wheel.beta2_nm is a single value, not a list"),
    ("controller.rate_hz[2]=choice:2,5", "controller.rate_hz is a single value"),
    ("scenario.wheel_speed_rpm[3]=relative:0.1", "index 3 is out of range (0..2)"),
    ("scenario.wheel_speed_rpm[999999999999]=relative:0.1", "expected section.key or section.key[i]"),
    ("compensation.wheels[7]=choice:true,false", "index 7 is out of range"),
    ("wheel.beta2_nm=choice:a,b", "wheel.beta2_nm: must be a number, got 'a'"),
    ("wheel.alpha=choice:0.5,x", "must be a number, got 'x'"),
    ("wheel.friction_model=choice:dahl,stribeck", "must be one of dahl, dahl_literal, coulomb"),
    ("wheel.friction_model=relative:0.1", "the field is one of dahl, dahl_literal, coulomb: use choice"),
    ("tach.magnitude_bits=uniform:10,14", "the field is an integer: use choice"),
    ("tach.magnitude_bits=choice:12,99", "tach.magnitude_bits: must be <= 24"),
    ("vehicle.gravity_gradient=scale:0,1", "the field is true or false"),
    ("scenario.wheel_speed_rpm=relative:0.1", "disperse one element"),
    ("wheel.beta2_nm=uniform:-1e308,1e308", "too wide to draw from"),
    ("wheel.beta2_nm=relative:1e308", "too wide to draw from"),
    ("wheel.beta2_nm=scale:-1.7e308,1.7e308", "too wide to draw from"),
    ("wheel.beta2_nm=normal:.inf", "must be finite"),
    ("wheel.beta2_nm=uniform:.nan,1", "must be finite"),
    ("wheel.beta2_nm=uniform:0,1" + "0" * 400, "at most 1000 values of at most 100 characters each"),
    ("wheel.beta2_nm=choice:" + "[" * 3000, "at most 1000 values of at most 100 characters each"),
    ("wheel.beta2_nm=uniform:0,1e999", "must be finite"),
    ("w" * 5000 + ".beta2_nm=relative:0.1", "unknown section 'www"),
    ("wheel." + "b" * 5000 + "=relative:0.1", "unknown key 'bbb"),
])
def test_MC_004_bad_vary_specs_refused_in_one_line_before_a_cluster(capsys, no_cluster, spec, needle):
    line = refused_one_line(capsys, ["--vary", spec], "--vary", needle)
    assert len(line) < 400


@pytest.mark.parametrize("argv, needle", [
    (["--seed", "-1"], "--seed -1: must be 0..2^63-1"),
    (["--seed", str(2 ** 63)], "must be 0..2^63-1"),
    (["--n", "0"], "--n 0: must be 1..1000000 runs per case"),
    (["--n", str(10 ** 9)], "runs per case"),
    (["--workers", "100000"], "--workers 100000: must be 0.."),
    (["--workers", "-2"], "--workers -2: must be 0.."),
    (["--batch", "0"], "--batch 0: must be 1..100000"),
])
def test_MC_004_population_arguments_bounded(capsys, no_cluster, argv, needle):
    refused_one_line(capsys, argv, needle)
    if argv[0] == "--seed":         # the engine refuses it too (rwdither design draws through it)
        with pytest.raises(cfgmod.ConfigError, match=r"^--seed .*: must be an integer 0..2\^63-1$"):
            mc.population({"nominal": mc.case_raw(_short(), None)}, {}, 1, int(argv[1]))


def test_MC_005_drawn_configs_validated_here_before_a_cluster(capsys, no_cluster):
    # alpha U(0.9, 1.2): about two thirds of the draws are >= 1, refused by the table's own bound
    refused_one_line(capsys, ["--vary", "wheel.alpha=uniform:0.9,1.2", "--case", "offset"],
                     "config error: montecarlo run ", "of case offset", "wheel.alpha=",
                     "wheel.alpha: must be < 1", "(range [0, 1))")
    # a check between sections (the duration against the control rate) is the validator's too
    refused_one_line(capsys, ["--vary", "scenario.duration_s=uniform:0.01,0.1"],
                     "montecarlo run 0 of case", "scenario.duration_s: must be at least one control cycle")
    # a draw beyond the field's physical range
    refused_one_line(capsys, ["--vary", "wheel.beta2_nm=scale:1e3,1e4"], "wheel.beta2_nm: must be <= 10")
    # the valid population passes the same check, and the check is what run_batch builds
    specs = _specs(n=2)
    mc.check_population(specs)
    assert mc.run_config(specs[0]).wheel.beta2_nm == specs[0].values["wheel.beta2_nm"]


def test_MC_005_designer_checks_its_population_before_flying(no_cluster):
    disp = {"wheel.alpha": mc.make_dispersion("wheel.alpha", {"uniform": [0.9, 1.2]})}
    with pytest.raises(cfgmod.ConfigError, match=r"^montecarlo run \d+ of case d0 .*wheel.alpha: must be < 1"):
        dz.evaluate(_short(), [dz.design_of(_short())], disp, n=4, seed=1)


@pytest.mark.parametrize("address, needle", [
    ("garbage", "expected tcp://HOST:PORT"),
    ("tcp://host", "expected tcp://HOST:PORT"),
    ("tcp://:8786", "is not a host name or address"),
    ("tcp://127.0.0.1:0", "port 0 is outside 1-65535"),
    ("tcp://127.0.0.1:99999", "port 99999 is outside 1-65535"),
    ("tcp://999.1.1.1:8786", "'999.1.1.1' is not an IPv4 address"),
    ("tcp://[::zz]:8786", "is not an IPv6 address"),
    ("udp://127.0.0.1:8786", "unknown scheme 'udp'://"),
    ("tcp://bad_host!:8786", "is not a host name or address"),
    ("tcp://127.0.0.1:8786/path", "expected tcp://HOST:PORT"),
    ("", "expected tcp://HOST:PORT"),
    ("tcp://\x00:1", "is not a host name or address"),
])
def test_MC_006_malformed_scheduler_address_one_line(capsys, no_cluster, monkeypatch, address, needle):
    monkeypatch.setattr(mc, "population", lambda *a, **k: pytest.fail("drew a population for a bad address"))
    refused_one_line(capsys, ["--scheduler", address], "--scheduler", needle)


def test_MC_006_scheduler_address_forms():
    assert mc.parse_scheduler("tcp://127.0.0.1:8786") == ("tcp://127.0.0.1:8786", "127.0.0.1", 8786)
    assert mc.parse_scheduler(" localhost:8786 ") == ("tcp://localhost:8786", "localhost", 8786)
    assert mc.parse_scheduler("TCP://[::1]:1") == ("tcp://[::1]:1", "::1", 1)
    assert mc.parse_scheduler("tcp://node-3.cluster.example:65535")[2] == 65535


def _listener(mode: str):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held = []

    def serve():
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            if mode == "stranger":
                c.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n" * 4)
                c.close()
            else:
                held.append(c)             # silent: accepts and never says a word
    threading.Thread(target=serve, daemon=True).start()
    return srv, held


@pytest.mark.parametrize("mode, needle", [("refused", "Connection refused"),
                                          ("silent", "nothing answered within 0.5 s"),
                                          ("stranger", "what answers is not a Dask scheduler")])
def test_MC_006_unreachable_scheduler_one_line(capsys, monkeypatch, tmp_path, mode, needle):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(mc, "CONNECT_TIMEOUT_S", 0.5, raising=False)
    monkeypatch.setattr(mc, "run_batch", lambda *a, **k: pytest.fail("flew a run"))
    if mode == "refused":
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()                       # nothing listens there now
        srv = held = None
    else:
        srv, held = _listener(mode)
        port = srv.getsockname()[1]
    try:
        refused_one_line(capsys, ["--scheduler", f"tcp://127.0.0.1:{port}"],
                         f"--scheduler tcp://127.0.0.1:{port}: cannot reach a Dask scheduler there", needle)
    finally:
        if srv is not None:
            srv.close()
            for c in held:
                c.close()


@pytest.mark.parametrize("content, needle", [
    (bytes(range(256)) * 4, "not UTF-8 text"),
    (b"\xff\xfew\x00h\x00e\x00e\x00l\x00:\x00", "not UTF-8 text"),            # UTF-16
    (b"wheel: {alpha: 0.9}\n\x89PNG\r\n\x1a\n\x00\x00", "line 2: not UTF-8 text"),
    (b"\x00\x01\x02 binary \x03", "not valid YAML"),
    (b"montecarlo: {dispersions: {5: {relative: 0.1}}}\n", "a path must be a string"),
    (b"montecarlo: {dispersions: {'wheel.beta2_nm[0]': {relative: 0.1}}}\n", "is a single value"),
    (b"montecarlo: {dispersions: {wheel.beta2_nm: {uniform: [-1.0e308, 1.0e308]}}}\n", "too wide"),
    (b"montecarlo: [1, 2]\n", "montecarlo: must be a mapping with 'dispersions'"),
    (b"montecarlo: {dispersions: {}, extra: 1}\n", "montecarlo: must be a mapping with 'dispersions'"),
])
def test_MC_007_binary_or_bad_config_file_one_line_naming_it(tmp_path, capsys, no_cluster, content, needle):
    p = tmp_path / "pop.yaml"
    p.write_bytes(content)
    refused_one_line(capsys, [str(p)], str(p), needle)


def test_MC_007_montecarlo_section_over_a_base(tmp_path):
    p = tmp_path / "pop.yaml"
    p.write_text("base: paper\nwheel: {alpha: 0.97}\nmontecarlo: {dispersions: {wheel.beta2_nm: {relative: 0.1}}}\n")
    cfg, disp = mc.load_config(p)
    assert cfg.wheel.alpha == 0.97 and cfg.wheel.beta2_nm == 0.014 and set(disp) == {"wheel.beta2_nm"}


# MC-008: the spec parser under generated input -----------------------------------------------------

HSET = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
NOMINAL_RAW = mc.case_raw(_short(), None)
PATHS = [f"{sec}.{k}" for sec, t in NOMINAL_RAW.items() for k in t]
spec_values = st.one_of(
    st.integers(-10 ** 400, 10 ** 400).map(str), st.floats().map(repr),
    st.floats(allow_subnormal=True, min_value=-1e-300, max_value=1e-300).map(repr),
    st.sampled_from(["1e308", "-1e308", "1.7e308", ".inf", "-.inf", ".nan", "true", "dahl", "rpm", "x", "[1,2]",
                     "{a: 1}", "~", "''", "0x10", "1_0", "2001-02-30", "&a 1", "*a", "!!python/none", ""]),
    st.text(max_size=6))
spec_paths = st.one_of(st.sampled_from(PATHS),
                       st.tuples(st.sampled_from(PATHS), st.integers(0, 5)).map(lambda t: f"{t[0]}[{t[1]}]"),
                       st.text(max_size=20))
spec_texts = st.one_of(
    st.tuples(spec_paths, st.sampled_from(mc.KINDS + ("none", "wobble", "")),
              st.lists(spec_values, max_size=4)).map(lambda t: f"{t[0]}={t[1]}:{','.join(t[2])}"),
    st.text(max_size=40))


def one_line(e: Exception) -> None:
    msg = str(e)
    assert msg and "\n" not in msg and len(msg) <= 600, msg[:2000]


@settings(max_examples=400, **HSET)
@given(st.lists(spec_texts, min_size=1, max_size=3))
def test_MC_008_spec_parser_gives_a_dispersion_or_one_line(specs):
    try:
        disp = mc.resolve_dispersions(None, "wheel", specs)
    except cfgmod.ConfigError as e:
        one_line(e)
        return
    for p, d in disp.items():
        assert isinstance(d, mc.Dispersion) and d.path == p
    pop = mc.population({"nominal": NOMINAL_RAW}, disp, 3, 1)      # drawing never raises
    for s in pop:
        for p, v in s.values.items():
            d = disp[p]
            assert d.kind == "choice" or isinstance(v, float), (p, v)
    try:
        mc.check_population(pop)
    except cfgmod.ConfigError as e:
        one_line(e)
        assert str(e).startswith("montecarlo run ")


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=200, **HSET)
@given(st.sampled_from(PATHS), st.one_of(finite, st.sampled_from([-1.7e308, -1e308, 1e308])),
       st.one_of(finite, st.sampled_from([1.7e308, 1e308, -1e308])))
def test_MC_008_numeric_ranges_draw_numbers_or_are_refused(path, a, b):
    lo, hi = min(a, b), max(a, b)
    try:
        d = mc.make_dispersion(path, {"uniform": [lo, hi]})
    except cfgmod.ConfigError as e:
        one_line(e)
        return
    v = d.draw(mc._rng(1, 0, path), None)
    assert lo <= v <= hi
