"""Numbers that say what they are: the bench's start rate reached (and a warning when it falls
short), a coast-down decay time the record is too short to measure (null, with the reason), the
crossing of a HIL run cut short (unknown, not "did not cross"), and one crossing time for the
sim's table, its JSON and its figures."""
from __future__ import annotations

import argparse
import functools
import json

import numpy as np
import pytest
from rwdither.analysis.metrics import coastdown_metrics, reach_zero_time_s, zero_crossing
from rwdither.fsw import config
from rwdither.harness import bench

FLIGHT = config.load()
SHORT = {"scenario": {"duration_s": 300.0, "wheel_speed_rpm": [283.0, 20.0, 0.0]}}


def _main(argv, capsys):
    from rwdither.tools.cli import main
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_HON_001_start_rate_reached_is_reported_and_a_short_one_warned(tmp_path, capsys, monkeypatch):
    """A spin-up that ends short of --rate (here: given 1.5 s instead of 60 s, as a wheel whose drag
    meets the torque limit first): the rate reached is in the metrics, and a warning (stderr and
    JSON) says it fell short. A reachable rate: no warning."""
    monkeypatch.setattr(bench, "spin_to", functools.partial(bench.spin_to, timeout_s=1.5))
    base = ["bench", "--emulated", "serial", "--experiment", "coastdown", "--duration", "2", "--no-calibration",
            "--out", str(tmp_path), "--json"]
    rc, out, err = _main([*base, "--rate", "40"], capsys)
    assert rc == 0, err
    d = json.loads(out)
    assert d["requested_rate_rad_s"] == 40.0
    assert 1.0 < d["start_rate_rad_s"] < 38.0
    assert len(d["warnings"]) >= 1 and "start rate" in d["warnings"][0] and "40 rad/s requested" in d["warnings"][0]
    assert any(ln.startswith("rwdither bench: warning: start rate") for ln in err.splitlines()), err
    monkeypatch.undo()                    # the spin-up's own 60 s
    rc, out, err = _main([*base, "--rate", "1"], capsys)
    d = json.loads(out)
    assert rc == 0 and d["start_rate_rad_s"] == pytest.approx(1.0, rel=bench.START_RATE_TOLERANCE)
    assert not any("start rate" in w for w in d["warnings"]) and "warning: start rate" not in err


def test_HON_002_reversal_reports_each_case_start_rate():
    r = bench.EmulatedRig(FLIGHT, "serial")
    r.start()
    try:
        m = bench.experiment_reversal(r, FLIGHT, argparse.Namespace(duration=2.0, rate=0.5), None,
                                      cases=("offset",))["metrics"]
    finally:
        r.close()
    assert m["cases"]["offset"]["start_rate_rad_s"] == pytest.approx(0.5, rel=0.05)
    assert m["warnings"] == []


def _ring(t_end_s: float, dt: float = 0.01):
    """A coast-down record: the rate reaches zero at 1 s, then T_r rings at 7.4 rad/s decaying with
    tau = 2.5 s from beta2 (3 % of beta2 after ~8.8 s)."""
    b2 = 0.014
    t = np.arange(0.0, t_end_s, dt)
    w = np.where(t < 1.0, 1.0 - t, 0.0)
    w[t >= 1.0] = -1e-6
    s = np.clip(t - 1.0, 0.0, None)
    tr = np.where(t < 1.0, b2, b2 * np.exp(-s / 2.5) * np.cos(7.4 * s))
    return t, w, tr, b2


def test_HON_003_a_decay_the_record_is_too_short_for_is_not_measured():
    t, w, tr, b2 = _ring(30.0)
    m = coastdown_metrics(t, w, tr, b2)
    assert m["decay_s"] == pytest.approx(8.7, abs=0.5) and m["decay_reason"] is None
    t, w, tr, b2 = _ring(3.0)               # ends 2 s after the stop, the ringing still at 45 % of beta2
    m = coastdown_metrics(t, w, tr, b2)
    assert m["decay_s"] is None
    assert "record ends" in m["decay_reason"] and "--duration" in m["decay_reason"]


def test_HON_004_bench_coastdown_too_short_says_decay_not_measured():
    r = bench.EmulatedRig(FLIGHT, "serial")
    r.start()
    try:
        m = bench.experiment_coastdown(r, FLIGHT, argparse.Namespace(duration=10.0, rate=10.0), None)["metrics"]
    finally:
        r.close()
    assert m["stop_t_s"] is not None            # the wheel stopped: only the decay is out of reach
    assert m["decay_s"] is None and m["decay_reason"]
    assert any("decay_s not measured" in w for w in m["warnings"])


def test_HON_005_hil_run_cut_short_leaves_the_crossing_unknown(tmp_path, capsys, monkeypatch):
    """The wheel lost mid-HIL: crossed is null (not false) and stderr does not claim it did not cross."""
    from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec
    from rwdither.tools import bench as tb
    real = tb.hb.experiment_zero_crossing

    def lost_mid_run(rig, flight, args, prog, case, source):
        rig.device.inject(FaultSpec(FaultKind.DROP, start_s=rig.clock.now_s() + 8.0))
        return real(rig, flight, args, prog, case, source)
    monkeypatch.setattr(tb.hb, "experiment_zero_crossing", lost_mid_run)
    rc, out, err = _main(["bench", "--emulated", "serial", "--experiment", "zero-crossing", "--duration", "30",
                          "--no-calibration", "--out", str(tmp_path), "--json"], capsys)
    d = json.loads(out)
    assert rc == 3 and d["measured"] is False, err
    assert d["crossed"] is None
    assert "did not cross zero" not in err and "device lost" in err


@pytest.fixture(scope="module")
def uncompensated():
    from rwdither.harness.simulation import run
    return run(FLIGHT.with_case("uncompensated").with_overrides(SHORT))[0]


def test_HON_006_one_crossing_time_in_metrics_and_figures(uncompensated, tmp_path, monkeypatch):
    """crossing_t_s is when the roll wheel reaches zero (not the middle of the stuck band), and the
    figure's title and dotted line give that same number."""
    from rwdither.tools import plots
    r = uncompensated
    m = r.metrics
    w = r.wheel_rate_mean_rad_s[:, 1]
    assert m["stuck_s"] > 10.0                     # a stuck wheel: the two definitions differ by ~stuck/2
    assert m["crossing_t_s"] == reach_zero_time_s(r.t_s, np.sign(w[0]) * w)
    assert zero_crossing(r.t_s, w)["crossing_t_s"] == m["crossing_t_s"]
    figs = []
    monkeypatch.setattr(plots.plt, "close", lambda fig=None: figs.append(fig))
    plots.case_figure(r, "uncompensated", tmp_path / "u.png")
    main_fig, zoom = figs
    assert f"crossing (reaches zero) at {m['crossing_t_s']:.1f} s" in main_fig._suptitle.get_text()
    for fig in (main_fig, zoom):
        lines = [ln for a in fig.axes for ln in a.get_lines() if ln.get_linestyle() == ":" and ln.get_color() == "r"]
        assert lines and all(ln.get_xdata()[0] == pytest.approx(m["crossing_t_s"]) for ln in lines)
    assert any("crossing" in t for a in main_fig.axes for t in a.get_legend_handles_labels()[1])
