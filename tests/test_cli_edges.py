"""The command line's sharp edges: every bad argument or path ends with one stderr line and exit
code 2 (never a traceback), logs are never clobbered by accident, --json is always valid JSON,
progress goes to stderr only. Every test works in its own temporary directory."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from rwdither.tools import cli
from rwdither.tools.cliutil import dumps, json_safe

SHORT = ["--set", "scenario.duration_s=60", "--set", "scenario.wheel_speed_rpm=[283,2,0]"]


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    c = capsys.readouterr()
    return rc, c.out, c.err


def one_error_line(err: str, command: str, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"rwdither {command}: "), err
    for n in needles:
        assert n in lines[0], err


# --- sim ------------------------------------------------------------------------------------------

def test_CLI_001_sim_config_directory(tmp_path, capsys):
    rc, out, err = run(capsys, "sim", tmp_path, "--out", tmp_path / "o")
    assert rc == 2 and out == ""
    one_error_line(err, "sim", "is a directory")


def test_CLI_002_sim_out_not_a_directory_or_not_creatable(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    rc, _, err = run(capsys, "sim", "--out", f)
    assert rc == 2
    one_error_line(err, "sim", "--out", "not a directory")
    rc, _, err = run(capsys, "sim", "--out", f / "sub")
    assert rc == 2
    one_error_line(err, "sim", "--out", "cannot create")
    assert f.read_text() == "x"


def test_CLI_003_sim_log_in_a_missing_directory_is_created(tmp_path, capsys):
    lp = tmp_path / "missing_dir" / "x.log.csv"
    rc, out, err = run(capsys, "sim", "--case", "offset", *SHORT, "--no-plots", "--out", tmp_path / "o",
                       "--log", lp, "--json")
    assert rc == 0, err
    assert json.loads(out)["logs"] == [str(lp)] and lp.stat().st_size > 0


def test_CLI_004_sim_log_never_clobbered(tmp_path, capsys):
    cfg = tmp_path / "my.yaml"
    cfg.write_text("base: paper\n")
    before = cfg.read_text()
    # the config itself: refused, even with --overwrite
    for extra in ([], ["--overwrite"]):
        rc, _, err = run(capsys, "sim", cfg, "--case", "offset", *SHORT, "--no-plots", "--out", tmp_path / "o",
                         "--log", cfg, *extra)
        assert rc == 2
        one_error_line(err, "sim", "own input file")
        assert cfg.read_text() == before
    old = tmp_path / "old.log.csv"
    old.write_text("precious\n")
    rc, _, err = run(capsys, "sim", "--case", "offset", *SHORT, "--no-plots", "--out", tmp_path / "o",
                     "--log", old)
    assert rc == 2
    one_error_line(err, "sim", "exists", "--overwrite")
    assert old.read_text() == "precious\n"
    rc, _, err = run(capsys, "sim", "--case", "offset", *SHORT, "--no-plots", "--out", tmp_path / "o",
                     "--log", old, "--overwrite")
    assert rc == 0, err
    assert old.read_text().startswith("#")
    rc, _, err = run(capsys, "sim", "--case", "offset", *SHORT, "--no-plots", "--out", tmp_path / "o",
                     "--log", "/dev/null")
    assert rc == 2
    one_error_line(err, "sim", "not a regular file")


def test_CLI_005_sim_default_outputs_are_replaced_on_a_rerun(tmp_path, capsys):
    """The main job writes its own logs into --out on every run: a rerun needs no --overwrite; the
    figure list names every figure written, the zooms included, and the wall time is the whole run."""
    for _ in range(2):
        rc, out, err = run(capsys, "sim", "--case", "offset", *SHORT, "--out", tmp_path / "o", "--json")
        assert rc == 0, err
    d = json.loads(out)                    # progress went to stderr: stdout is the JSON alone
    figs = [Path(f) for f in d["figures"]]
    assert {f.name for f in figs} == {"offset.png", "offset_zoom.png", "comparison.png", "dither_aliasing.png"}
    assert all(f.stat().st_size > 1000 for f in figs)
    assert {p.name for p in (tmp_path / "o").glob("*.png")} == {f.name for f in figs}
    assert d["wall_s"] >= d["simulation_wall_s"] > 0


# --- coastdown ------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, needle", [(["--duration", "2"], "did not stop"),
                                          (["--duration", "0"], "--duration"),
                                          (["--duration", "nan"], "--duration"),
                                          (["--rate", "0"], "--rate"),
                                          (["--rate=-inf"], "--rate")])
def test_CLI_006_coastdown_bad_numbers(tmp_path, capsys, argv, needle):
    rc, out, err = run(capsys, "coastdown", "--no-sensitivity", "--out", tmp_path, *argv)
    assert rc == 2 and out == ""
    one_error_line(err, "coastdown", needle)


def test_CLI_007_coastdown_log_refused_if_it_exists(tmp_path, capsys):
    lp = tmp_path / "c.log.csv"
    lp.write_text("keep\n")
    rc, _, err = run(capsys, "coastdown", "--no-sensitivity", "--out", tmp_path, "--log", lp)
    assert rc == 2 and lp.read_text() == "keep\n"
    one_error_line(err, "coastdown", "exists")


# --- sweep ----------------------------------------------------------------------------------------

def test_CLI_008_sweep_parameter_names_are_plain_identifiers(capsys):
    from rwdither.tools.sweep import GRID
    assert all(k.isidentifier() for k in GRID)
    args = cli.build_parser().parse_args(["sweep", "--param", "alpha", "--param", "rate_estimator"])
    assert args.param == ["alpha", "rate_estimator"]
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--help"])
    help_text = capsys.readouterr().out
    for k in GRID:
        assert k in help_text


# --- bench ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [["--duration", "inf"], ["--duration", "nan"], ["--duration", "-5"],
                                  ["--duration", "1e-6"],
                                  ["--experiment", "zero-crossing", "--start", "1e9"],
                                  ["--experiment", "zero-crossing", "--start", "nan"],
                                  ["--experiment", "zero-crossing", "--start", "1400"]])
def test_CLI_009_bench_bad_numbers(tmp_path, capsys, argv):
    rc, out, err = run(capsys, "bench", "--emulated", "serial", "--out", tmp_path, "--json", *argv)
    assert rc == 2 and out == ""
    one_error_line(err, "bench", argv[-2])


def test_CLI_010_bench_duration_bounds_the_dither_sweep(tmp_path, capsys):
    rc, out, err = run(capsys, "bench", "--emulated", "serial", "--experiment", "dither-sweep",
                       "--duration", "2", "--out", tmp_path, "--json")
    assert rc == 0, err
    d = json.loads(out)
    # five dwells of 0.4 s at 5 Hz: 10 control cycles, not the 50 s the slowest dither would take
    assert d["cycles"] <= 2 * 5 + 5


def test_CLI_011_bench_prints_a_table_without_float_noise(tmp_path, capsys):
    rc, out, err = run(capsys, "bench", "--emulated", "serial", "--experiment", "dither-sweep",
                       "--duration", "2", "--out", tmp_path)
    assert rc == 0, err
    assert "{" not in out and out.startswith("rwdither bench dither-sweep")
    assert "gamma_rad_s" in out and "cycles" in out
    for tok in out.split():
        if tok.replace(".", "", 1).isdigit() and "." in tok:      # at most 4 significant digits
            assert len(tok.replace(".", "").lstrip("0")) <= 4, tok


def test_CLI_012_bench_log_refused_if_it_exists(tmp_path, capsys):
    lp = tmp_path / "run.log.csv"
    lp.write_text("keep\n")
    rc, _, err = run(capsys, "bench", "--emulated", "serial", "--experiment", "dither-sweep", "--duration", "2",
                     "--out", tmp_path, "--log", lp)
    assert rc == 2 and lp.read_text() == "keep\n"
    one_error_line(err, "bench", "exists")
    rc, _, err = run(capsys, "bench", "--emulated", "serial", "--experiment", "dither-sweep", "--duration", "2",
                     "--out", tmp_path, "--log", lp, "--overwrite")
    assert rc == 0, err


def test_CLI_013_json_never_holds_nan():
    doc = json_safe({"a": float("nan"), "b": [float("inf"), 1.5], "c": {"d": -math.inf}, "e": 3})
    assert doc == {"a": None, "b": [None, 1.5], "c": {"d": None}, "e": 3}
    json.loads(dumps({"x": float("nan")}))


# --- emulate --------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [["--cycle-hz", "0"], ["--cycle-hz", "nan"], ["--node-id", "0"],
                                  ["--node-id", "128"], ["--rate-rpm", "nan"], ["--duration", "-1"],
                                  ["--duration", "inf"]])
def test_CLI_014_emulate_bad_arguments_refused_before_it_starts(capsys, argv):
    rc, out, err = run(capsys, "emulate", *argv)
    assert rc == 2 and out == ""
    one_error_line(err, "emulate", argv[0])


def test_CLI_015_emulate_write_config_into_a_missing_directory(tmp_path):
    target = tmp_path / "missing_dir" / "b.yaml"
    p = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--wheel-bus", "serial",
                        "--write-config", str(target), "--duration", "0.3"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr and "serial_wheel" in target.read_text()
    p = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--write-config", str(tmp_path),
                        "--duration", "0.3"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "is a directory" in p.stderr


def test_CLI_016_progress_library_on_stderr_only(tmp_path):
    """A redirected run still shows progress (plain lines on stderr); stdout holds only the JSON."""
    p = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "sim", "--case", "offset", *SHORT,
                        "--no-plots", "--no-logs", "--out", str(tmp_path), "--json"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    json.loads(p.stdout)
    assert "\r" not in p.stderr


def test_CLI_017_progress_redirected_is_whole_lines():
    import io

    from rwdither.tools.progress import Progress
    f = io.StringIO()
    with Progress("sim 1 case(s)", 1500.0, unit="s simulated", file=f, delay_s=0.0) as bar:
        for k in range(1, 16):
            bar(k * 100.0, 1500.0)
    text = f.getvalue()
    assert "\r" not in text and text.endswith("\n")
    assert text.splitlines()[-1].startswith("sim 1 case(s): 100%") and "1500/1500 s simulated" in text


# --- outputs checked before the work, results printed before the files --------------------------

DESIGN_SMALL = ["--n", "2", "--trials", "1", "--generation", "1", "--workers", "0",
                "--set", "scenario.duration_s=60", "--set", "scenario.wheel_speed_rpm=[283,2,0]"]


@pytest.fixture(scope="module")
def zc_log(tmp_path_factory):
    """A short zero-crossing flight log (the motor drives the wheel through zero: beta2 and D only)."""
    from test_identify import write_zero_crossing_log
    p = tmp_path_factory.mktemp("zc") / "zero_crossing.log.csv"
    write_zero_crossing_log(p)
    return p


def _no_space(*_a, **_k):
    raise OSError(28, "No space left on device")


def test_CLI_018_design_write_config_checked_before_the_search(tmp_path, capsys):
    for target, needle in ((tmp_path, "is a directory"), (tmp_path / "afile" / "x.yaml", "cannot create")):
        (tmp_path / "afile").write_text("x")
        rc, out, err = run(capsys, "design", *DESIGN_SMALL, "--write-config", target)
        assert rc == 2 and out == ""
        one_error_line(err, "design", "--write-config", needle)      # no search ran: no progress line


def test_CLI_019_identify_outputs_checked_before_the_fit(tmp_path, capsys):
    log = tmp_path / "tach.csv"
    log.write_text("t_s,rate_rad_s\n0.0,1.0\n")          # too short to fit: the outputs are checked first
    for option in ("--write-config", "--plot"):
        rc, out, err = run(capsys, "identify", log, option, tmp_path)
        assert rc == 2 and out == ""
        one_error_line(err, "identify", option, "is a directory")


def test_CLI_020_coastdown_out_checked_before_the_simulation(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    # --duration 2 would fail after the simulation ("did not stop"): --out is refused before it
    rc, out, err = run(capsys, "coastdown", "--no-sensitivity", "--duration", "2", "--out", f)
    assert rc == 2 and out == ""
    one_error_line(err, "coastdown", "--out", "not a directory")


def test_CLI_021_results_printed_before_the_files(tmp_path, capsys, monkeypatch, zc_log):
    """A write that fails after the checks (a full disk) still leaves the results on stdout."""
    from rwdither.tools import coastdown, design, identify
    monkeypatch.setattr(coastdown, "_figure", _no_space)
    rc, out, err = run(capsys, "coastdown", "--no-sensitivity", "--out", tmp_path / "c")
    assert rc == 2 and "eigenvalues (Eq. 7)" in out and "damped frequency" in out
    one_error_line(err, "coastdown", "No space left")
    monkeypatch.setattr(identify, "_write_config", _no_space)
    rc, out, err = run(capsys, "identify", zc_log, "--fit", "beta2,D", "--write-config", tmp_path / "w.yaml")
    assert rc == 2 and "beta2" in out and "rms torque residual" in out
    one_error_line(err, "identify", "No space left")
    monkeypatch.setattr(design, "write_config", _no_space)
    rc, out, err = run(capsys, "design", *DESIGN_SMALL, "--json", "--write-config", tmp_path / "d.yaml")
    assert rc == 2 and json.loads(out)["best"]["offset_nm"] > 0
    assert [ln for ln in err.splitlines() if "No space left" in ln]


def test_CLI_022_design_from_a_zero_crossing_log_with_fit(tmp_path, capsys, zc_log):
    """identify refuses alpha on a log whose motor drives the wheel through zero and names --fit
    beta2,D: design takes that option and passes it to the identification."""
    rc, out, err = run(capsys, "design", "--from-log", zc_log, *DESIGN_SMALL)
    assert rc == 2 and out == ""
    one_error_line(err, "design", "identify failed", "--fit beta2,D")
    cfg = tmp_path / "mywheel.yaml"
    rc, out, err = run(capsys, "design", "--from-log", zc_log, "--fit", "beta2,D", *DESIGN_SMALL, "--json",
                       "--write-config", cfg)
    assert rc == 0, err
    j = json.loads(out)
    assert abs(j["identified"]["beta2"] / 0.014 - 1) < 0.02 and abs(j["identified"]["D"] / 0.009 - 1) < 0.02
    from rwdither.fsw import config as cfgmod
    assert cfgmod.load(cfg).wheel.beta2_nm == pytest.approx(j["identified"]["beta2"])
    rc, out, err = run(capsys, "design", "--fit", "beta2,D", *DESIGN_SMALL)
    assert rc == 2 and out == ""
    one_error_line(err, "design", "--fit", "--from-log")
