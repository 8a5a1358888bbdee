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
