"""`rwdither coastdown`: the Eq. 7 eigenvalues and the Fig. 3b coast-to-rest, through the CLI and its JSON contract."""
import json
from pathlib import Path

import pytest
from rwdither.tools import cli


def test_COA_001_coastdown_json_contract_and_paper_numbers(tmp_path, capsys):
    rc = cli.main(["coastdown", "--json", "--out", str(tmp_path), "--no-sensitivity"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    # the contract: eigenvalues as [re, im] pairs, damped frequency, decay time
    assert {"eigenvalues", "damped_freq_rad_s", "decay_s"} <= set(d)
    ev = sorted(d["eigenvalues"], key=lambda e: e[1])
    assert all(len(e) == 2 for e in ev)
    # Eq. 7: -D/2J +/- j sqrt(beta1 beta2^2 / J - (D/2J)^2) = -0.105 +/- j7.456 (paper: -0.1 +/- j7.45)
    sigma = 0.009 / (2 * 0.043)
    assert ev[0][0] == pytest.approx(-sigma, rel=1e-9)
    assert ev[1][1] == pytest.approx((12200 * 0.014 ** 2 / 0.043 - sigma ** 2) ** 0.5, rel=1e-9)
    assert ev[0][1] == pytest.approx(-ev[1][1])
    # Fig. 3b: ringing near the rest frequency (the nonlinear spring is softer than the linear 7.46),
    # and the 8 s decay the paper measured, which the default alpha is chosen to reproduce
    # (tolerance: 1 s, one ringing period is 0.85 s; the linear model says 2J/D = 9.6 s to 1/e, ~33 s to 3 %)
    assert 7.0 < d["damped_freq_rad_s"] < 7.46
    assert d["decay_s"] == pytest.approx(8.0, abs=1.0)
    assert Path(d["figure"]).parent == tmp_path and Path(d["figure"]).exists()


def test_COA_002_coastdown_bad_option_exit_2(tmp_path, capsys):
    assert cli.main(["coastdown", "--out", str(tmp_path), "--set", "wheel.alpha=1.5"]) == 2
    assert "wheel.alpha" in capsys.readouterr().err
