"""Inputs refused in one line before any work (REQ CLI-023, CLI-024)."""
from __future__ import annotations

from rwdither.tools.cli import main


def test_CLI_023_design_checks_its_population_arguments_as_montecarlo_does(capsys):
    rc = main(["design", "--seed", "-1", "--trials", "1", "--n", "2"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--seed -1" in err and "Traceback" not in err
    rc = main(["design", "--trials", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "--trials" in err


def test_CLI_024_a_binary_bench_config_is_one_line(tmp_path, capsys):
    p = tmp_path / "bench.yaml"
    p.write_bytes(b"\xff\xfe\x00bench:\x00\x81\x82")
    rc = main(["bench", str(p), "--experiment", "reversal"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and str(p) in err and "Traceback" not in err


def test_CLI_025_the_tests_write_no_cache_where_they_run(tmp_path):
    """pytest's cache and hypothesis's example database stay out of the directory the tests run in."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    proj = tmp_path / "proj"
    (proj / "tests").mkdir(parents=True)
    shutil.copy(root / "pyproject.toml", proj / "pyproject.toml")
    shutil.copy(root / "tests" / "conftest.py", proj / "tests" / "conftest.py")
    (proj / "tests" / "test_tiny.py").write_text(
        "from hypothesis import given, strategies as st\n\n"
        "@given(st.integers())\ndef test_int(x):\n    assert x == x\n")
    # the project's own pytest options (pyproject.toml) and conftest, as the README's test command runs them
    r = subprocess.run([sys.executable, "-m", "pytest", "tests/test_tiny.py"], cwd=proj, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert not (proj / ".hypothesis").exists() and not (proj / ".pytest_cache").exists()
    assert not (proj / "tests" / ".hypothesis").exists()


def test_TLM_LOG_008_a_status_beyond_64_bits_is_logged_as_rejected_and_reads_back(tmp_path):
    """A sample status the log cannot hold (an integer beyond int64) is written as ERROR, so the log
    the recorder wrote reads back (the reader refuses out-of-range integers)."""
    from rwdither.fsw import config
    from rwdither.fsw.app import FlightSoftware, FlightTables
    from rwdither.fsw.interfaces import AttitudeSample, CycleInputs, SampleStatus, TachSample, TorqueSample
    from rwdither.fsw.telemetry.channels import record_columns
    from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
    from rwdither.fsw.telemetry.recorder import record_row
    from rwdither.ground.logs import read_log
    cfg = config.load()
    fsw = FlightSoftware(FlightTables.from_config(cfg), 3)
    inp = CycleInputs(0.0, [TachSample(0.0, 3, 0, 1)] * 3,
                      AttitudeSample(0.0, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0, status=2 ** 63),
                      TorqueSample(0.0, 0.0, 0, status=2 ** 64))
    row = record_row(inp, fsw.step(inp), 3)
    cols = dict(zip(record_columns(3), row, strict=True))
    assert cols["att_status"] == int(SampleStatus.ERROR) and cols["torque_sensor_status"] == int(SampleStatus.ERROR)
    p = tmp_path / "r.log.csv"
    with TelemetryLogWriter(p, make_meta(cfg, kind="sim"), record_columns(3)) as w:
        w.write_row(row)
    assert read_log(p).data["att_status"][0] == int(SampleStatus.ERROR)
