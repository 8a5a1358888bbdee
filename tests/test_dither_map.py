"""``rwdither dither-map``: output contract and the physics of the paper's Fig. 4 experiment.

Paper claims (Stetson 1993, Fig. 4, C2 = beta2 on the Table 1 wheel at zero mean speed):
low gamma (0.25 rad/s) gives a relay-like +/-0.014 N-m characteristic; at 22 rad/s the friction
follows a smooth ellipse under one half of the coulomb torque.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from rwdither.analysis import dither_map as adm
from rwdither.fsw import config
from rwdither.sim.wheel import WheelBatch
from rwdither.tools import cli
from rwdither.tools import dither_map as dm

P = config.load().wheel
B2 = P.beta2_nm


def _close(a: float, b: float) -> bool:
    return abs(a - b) < 1e-9


@pytest.fixture(scope="module")
def paper_grid():
    """The paper's points only (C2 = beta2, 2 beta2 x six frequencies), default settling plan."""
    amps, gams = adm.grid_axes(P, n_amp=0, n_freq=0)
    return adm.run_grid(P, amps, gams, dt_s=2.5e-3)


def test_DMAP_001_cli_json_keys_and_paper_points(tmp_path, capsys):
    rc = cli.main(["dither-map", "--json", "--out", str(tmp_path), "--amp-points", "3",
                   "--freq-points", "4", "--sweep-s", "60", "--no-figures"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"grid", "sweep"} <= set(doc)
    assert json.loads((tmp_path / "dither_map.json").read_text())["grid"] == doc["grid"]
    for e in doc["grid"]:
        assert {"c2_nm", "gamma_rad_s", "peak_friction_nm", "mean_abs_friction_nm"} <= set(e)
        assert all(math.isfinite(e[k]) for k in ("peak_friction_nm", "mean_abs_friction_nm"))
        assert 0.0 <= e["mean_abs_friction_nm"] <= e["peak_friction_nm"]
    pts = {(round(e["c2_nm"] / B2, 9), e["gamma_rad_s"]) for e in doc["grid"]}
    for c in (1.0, 2.0):
        for g in adm.PAPER_GAMMAS_RAD_S:
            assert (c, g) in pts
    amps = sorted({e["c2_nm"] for e in doc["grid"]})
    gams = sorted({e["gamma_rad_s"] for e in doc["grid"]})
    assert amps[0] == pytest.approx(0.5 * B2) and amps[-1] == pytest.approx(2.0 * B2)
    assert gams[0] == 0.25 and gams[-1] == pytest.approx(5 * P.rest_frequency_rad_s, rel=0.03)
    assert len(doc["grid"]) == len(amps) * len(gams)              # full rectangular grid
    s = doc["sweep"]
    assert s["gamma_start_rad_s"] == 0.25 and s["gamma_end_rad_s"] == 22.0
    assert s["c2_nm"] == B2 and s["duration_s"] == 60.0
    for k in ("low_gamma", "high_gamma"):
        assert {"peak_friction_nm", "mean_abs_friction_nm", "peak_rate_rad_s"} <= set(s[k])
    assert len(doc["paper_points"]) == 12
    assert doc["figures"] == []


def test_DMAP_002_cli_table_and_figures(tmp_path, capsys):
    rc = cli.main(["dither-map", "--out", str(tmp_path), "--amp-points", "2", "--freq-points", "3",
                   "--sweep-s", "40"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "relay +/-0.014 N-m" in text and "ellipse, |y| < beta2/2" in text
    for name in ("dither_sweep_fig4.png", "dither_map.png"):
        png = (tmp_path / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_DMAP_003_cli_rejects_bad_options(tmp_path, capsys):
    assert cli.main(["dither-map", "--out", str(tmp_path), "--dt", "0"]) == 2
    assert cli.main(["dither-map", "--out", str(tmp_path), "--sweep-s", "-1"]) == 2
    assert cli.main(["dither-map", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "no such config file" in capsys.readouterr().err


def test_DMAP_004_grid_is_one_batch_run(monkeypatch):
    """All grid points go through a single WheelBatch.run call (one wheel per point)."""
    calls = []
    orig = WheelBatch.run

    def spy(self, *a, **k):
        calls.append(self.n)
        return orig(self, *a, **k)

    monkeypatch.setattr(WheelBatch, "run", spy)
    amps, gams = adm.grid_axes(P, n_amp=2, n_freq=2)
    grid, _ = adm.run_grid(P, amps, gams, settle_s=5.0, average_s=2.0)
    assert calls == [amps.size * gams.size] == [len(grid)]


def test_DMAP_005_steady_state_plan():
    """Settle >= 3 periods of the slowest dither and >= 5 decay times 2J/D; whole periods averaged."""
    amps, gams = adm.grid_axes(P)
    plan = adm.steady_state_plan(P, gams, 2.5e-3)
    assert plan["settle_s"] >= 3 * 2 * math.pi / 0.25 - 1e-9
    assert plan["settle_s"] >= 5 * 2 * P.inertia_kg_m2 / P.viscous_nm_s_rad
    assert plan["record_every_s"] <= 2 * math.pi / max(gams) / 25


def test_DMAP_006_low_gamma_peak_friction_is_beta2(paper_grid):
    """Paper: at gamma = 0.25 rad/s, C2 = beta2, friction reaches the coulomb level +/-0.014 N-m.
    Model: peak |y| = 0.97 beta2 (tolerance: 0.9..1.0 beta2; a Dahl spring only tends to beta2)."""
    grid, _ = paper_grid
    e = next(e for e in grid if _close(e["c2_nm"], B2) and e["gamma_rad_s"] == 0.25)
    assert 0.9 * B2 <= e["peak_friction_nm"] <= 1.0 * B2
    # at twice the amplitude the wheel slides further but friction still saturates at beta2
    e2 = next(e for e in grid if _close(e["c2_nm"], 2 * B2) and e["gamma_rad_s"] == 0.25)
    assert 0.95 * B2 <= e2["peak_friction_nm"] <= 1.0 * B2
    assert e2["peak_rate_rad_s"] > 10 * e["peak_rate_rad_s"]


def test_DMAP_007_low_gamma_characteristic_is_relay_like():
    """One steady cycle at 0.25 rad/s, C2 = beta2: y reverses sign while the wheel is nearly
    stopped (|w| < 10 % of its peak) and stays above 0.8 beta2 whenever |w| > 40 % of its peak."""
    b = WheelBatch(P, 1, 0.0, dt_s=2.5e-3)
    b.y[:] = 0.0
    period = 2 * math.pi / 0.25
    b.run(3 * period, amp_nm=B2, gamma_rad_s=0.25, t_ref_s=0.0)
    rec = b.run(period, amp_nm=B2, gamma_rad_s=0.25, t_ref_s=0.0, record_every_s=5e-3)
    w, y = rec["rate_rad_s"][:, 0], rec["friction_nm"][:, 0]
    wpk = np.max(np.abs(w))
    flips = np.nonzero(np.signbit(y[:-1]) != np.signbit(y[1:]))[0]
    assert len(flips) == 2
    assert np.all(np.abs(w[flips]) < 0.1 * wpk)
    assert np.min(np.abs(y[np.abs(w) > 0.4 * wpk])) > 0.8 * B2


def test_DMAP_008_high_gamma_friction_below_half_coulomb(paper_grid):
    """Paper: at 22 rad/s (3 x rest frequency), C2 = beta2, |y| stays under beta2/2. Model: 0.13 beta2,
    within 5 % of the linear pre-sliding spring's forced response (the bearing never slides)."""
    grid, _ = paper_grid
    e = next(e for e in grid if _close(e["c2_nm"], B2) and e["gamma_rad_s"] == 22.0)
    assert e["peak_friction_nm"] < 0.5 * B2
    lin = adm.linear_spring_peak_nm(P, B2, 22.0)
    assert e["peak_friction_nm"] == pytest.approx(lin, rel=0.05)
    # the paper's design rule, C2 <= 2 beta2 at 3..5 x rest frequency, keeps |y| under beta2/2
    for e in grid:
        if 2.9 * P.rest_frequency_rad_s <= e["gamma_rad_s"] <= 5.05 * P.rest_frequency_rad_s:
            assert e["peak_friction_nm"] < 0.5 * B2, e


def test_DMAP_009_resonant_dither_is_bounded_by_breakaway(paper_grid):
    """At the rest frequency a linear spring would ring to Q x C2 (0.5 N-m); the bearing breaks away
    instead and friction stays under beta2."""
    grid, _ = paper_grid
    e = next(e for e in grid if _close(e["c2_nm"], B2) and e["gamma_rad_s"] == 7.45)
    assert adm.linear_spring_peak_nm(P, B2, 7.45) > 30 * B2
    assert e["peak_friction_nm"] < B2


def test_DMAP_010_map_is_steady(paper_grid):
    """Doubling the settling and averaging times changes peak and mean |y| by < 0.5 %."""
    grid, plan = paper_grid
    sel = [e for e in grid if _close(e["c2_nm"], B2)]
    again, _ = adm.run_grid(P, [B2], [e["gamma_rad_s"] for e in sel],
                           settle_s=2 * plan["settle_s"], average_s=2 * plan["average_s"])
    for a, b in zip(sel, again, strict=False):
        assert b["peak_friction_nm"] == pytest.approx(a["peak_friction_nm"], rel=5e-3)
        assert b["mean_abs_friction_nm"] == pytest.approx(a["mean_abs_friction_nm"], rel=5e-3)
        assert abs(b["mean_rate_rad_s"]) < 1e-3           # zero mean speed held


def test_DMAP_011_sweep_reproduces_fig4_ends():
    """The 300 s sweep: first cycle peak |y| >= 0.9 beta2; above 19.8 rad/s peak |y| < beta2/2."""
    sw = adm.run_sweep(P)
    s = sw["summary"]
    assert s["duration_s"] == 300.0 and s["gamma_rate_rad_s2"] == pytest.approx(21.75 / 300)
    assert s["low_gamma"]["peak_friction_nm"] >= 0.9 * B2
    assert s["high_gamma"]["peak_friction_nm"] < 0.5 * B2
    assert s["overall"]["peak_friction_nm"] <= 1.0 * B2
    assert np.max(np.abs(sw["dither_nm"])) == pytest.approx(B2, rel=1e-4)
    # the dither reported is the one applied: it equals the motor torque (no command, no clamp)
    np.testing.assert_allclose(sw["motor_torque_nm"], sw["dither_nm"], atol=1e-12)


def test_DMAP_012_paper_table_rows():
    amps, gams = adm.grid_axes(P, n_amp=0, n_freq=0)
    assert list(amps / B2) == [1.0, 2.0] and list(gams) == list(adm.PAPER_GAMMAS_RAD_S)
    grid = [{"c2_nm": a, "gamma_rad_s": g, "peak_friction_nm": 0.0, "mean_abs_friction_nm": 0.0,
             "peak_rate_rad_s": 0.0} for a in amps for g in gams]
    rows = adm.paper_table(grid, P)
    assert len(rows) == 12
    assert "relay" in rows[0]["paper"]
    assert "beta2/2" in next(r for r in rows if r["gamma_rad_s"] == 22.0 and r["c2_over_beta2"] == 1)["paper"]
    text = dm.format_table(rows, P)
    assert text.count("\n") == 13


def test_DMAP_013_small_slow_dither_is_held_by_the_spring():
    """C2 = beta2/2 at 0.25 rad/s never breaks the bearing away: y follows the drive torque
    quasi-statically, so peak |y| = C2 and mean |y| = 2 C2 / pi (both within 1 %)."""
    grid, _ = adm.run_grid(P, [0.5 * B2], [0.25])
    e = grid[0]
    assert e["peak_friction_nm"] == pytest.approx(0.5 * B2, rel=0.01)
    assert e["mean_abs_friction_nm"] == pytest.approx(2 * 0.5 * B2 / math.pi, rel=0.01)
    assert e["peak_rate_rad_s"] < 0.01


def test_DMAP_014_json_writer_turns_non_finite_into_null():
    """A diverging run (e.g. dahl_literal) must still give strict JSON: NaN/inf -> null."""
    doc = dm._json_safe({"grid": [{"peak_friction_nm": float("nan"), "c2_nm": np.float64(0.014),
                                   "periods_averaged": np.int64(3)}], "x": [math.inf, 1.0]})
    text = json.dumps(doc, allow_nan=False)
    assert json.loads(text) == {"grid": [{"peak_friction_nm": None, "c2_nm": 0.014,
                                          "periods_averaged": 3}], "x": [None, 1.0]}
