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
