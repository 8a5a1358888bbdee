"""rwdither sweep: the sensitivity runs and their JSON."""
import json

from rwdither.tools.cli import main

SHORT = ["--set", "scenario.duration_s=300", "--set", "scenario.wheel_speed_rpm=[283,20,0]"]


def test_SWP_001_sweep_json_points_and_best(tmp_path, capsys):
    rc = main(["sweep", "--param", "rate_hz", "--param", "rate_estimator", *SHORT,
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    pts = d["points"]
    # 2 rates x 4 cases + 4 estimator settings x 4 cases
    assert len(pts) == 8 + 16
    for p in pts:
        assert {"param", "value", "case", "peak_roll_error_arcsec", "stuck_s", "crossing_t_s"} <= set(p)
    assert {p["value"] for p in pts if p["param"] == "rate_hz"} == {2.0, 5.0}
    # the estimator with its sign rule beats the paper's controller on the offset case
    off = {p["value"]: p["peak_roll_error_arcsec"] for p in pts
           if p["param"] == "rate_estimator" and p["case"] == "offset"}
    assert off["on/estimate"] < off["off/command"]
    assert d["best"]["case"] != "uncompensated"
    assert (tmp_path / "sweep.png").stat().st_size > 1000


def test_SWP_002_unknown_param_refused(capsys):
    import pytest
    with pytest.raises(SystemExit):
        main(["sweep", "--param", "nope"])
    assert "invalid choice" in capsys.readouterr().err
