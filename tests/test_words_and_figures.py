"""Words and pictures that say what they show: the emulator's second-client warning only for a
second client, the bench coast-down figure's measured torque within its data, the Monte Carlo
figure's ticks apart, identical cases each visible and named so, the paper's column only beside the
paper's own cases, a bench config without its wheel section refused by name, sim's --log names,
identify's statistical sigma named so, --help for every option, --version, montecarlo's start-up."""
from __future__ import annotations

import argparse
import json
import logging
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from rwdither.fsw import config
from rwdither.tools import cli

REPO = Path(__file__).resolve().parents[1]
FLIGHT = config.load()
SHORT = {"scenario": {"duration_s": 300.0, "wheel_speed_rpm": [283.0, 20.0, 0.0]}}


def _run(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    c = capsys.readouterr()
    return rc, c.out, c.err


@pytest.fixture
def figures(monkeypatch):
    """The matplotlib figures the code under test closes, kept open for inspection."""
    import matplotlib.pyplot as plt
    kept: list = []
    monkeypatch.setattr(plt, "close", lambda fig=None: kept.append(fig))
    yield kept
    monkeypatch.undo()                   # the real close, for the figures kept
    for f in kept:
        plt.close(f)


# --- the emulator's SLCAN adapter -----------------------------------------------------------------

@pytest.fixture
def bridge():
    from rwdither.harness.emulate import SlcanBridge
    ch = f"wf-{uuid.uuid4().hex[:10]}"
    vb = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    br, _ = SlcanBridge.open_pty(vb)
    try:
        yield br
    finally:
        br.stop()
        vb.shutdown()


def _session(br, frames: int = 3) -> None:
    for cmd in ("C", "S6", "", "O"):                  # python-can's slcan opening
        br.handle(cmd)
    for _ in range(frames):
        assert br.handle("t0001AA") == b"z\r"


def test_WAF_001_a_normal_close_is_not_a_second_client(bridge, caplog):
    caplog.set_level(logging.WARNING, logger="rwdither")
    _session(bridge)
    bridge.handle("C")                               # the bench stops: its shutdown closes the channel
    _session(bridge)                                 # the next bench run against the same emulator
    bridge.handle("C")
    assert bridge.counters["reopened"] == 0
    assert not [r for r in caplog.records if "second client" in r.getMessage()]


def test_WAF_002_a_second_client_on_the_pty_is_warned_about(bridge, caplog):
    caplog.set_level(logging.WARNING, logger="rwdither")
    _session(bridge)
    bridge.handle("C")                               # a second client opens the pty: C, S6, O ...
    bridge.handle("S6")
    assert bridge.counters["reopened"] == 1
    assert [r for r in caplog.records if "second client" in r.getMessage()]
    caplog.clear()
    _session(bridge)
    bridge.handle("C")                               # ... or the first client's frames after its close
    assert bridge.handle("t0001AA") == b"\a"
    assert bridge.counters["reopened"] == 2 and [r for r in caplog.records if "second client" in r.getMessage()]


# --- bench figures ---------------------------------------------------------------------------------

def _coast_series(t_end_s: float = 20.0):
    from rwdither.analysis.metrics import coastdown_metrics
    b2 = FLIGHT.wheel.beta2_nm
    t = np.arange(0.0, t_end_s, 0.01)
    w = np.where(t < 5.0, 2.0 * (5.0 - t) / 5.0, -1e-6)
    s = np.clip(t - 5.0, 0.0, None)
    tr = np.where(t < 5.0, b2, b2 * np.exp(-s / 2.5) * np.cos(7.4 * s))
    return t, w, tr, coastdown_metrics(t, w, tr, b2)


def test_WAF_003_bench_coastdown_figure_says_measured_and_stays_within_the_data(tmp_path, figures):
    from rwdither.tools import bench_plots as tb
    t, w, tr, m = _coast_series()
    args = argparse.Namespace(experiment="coastdown")
    made = tb.figures({"loop": object(), "series": (t, w, tr, m)}, FLIGHT, args, tmp_path)
    assert made == [str(tmp_path / "bench_coastdown.png")]
    fig = figures[-1]
    labels = [lbl for a in fig.axes for lbl in a.get_legend_handles_labels()[1]]
    assert any("measured reaction torque" in lbl for lbl in labels), labels
    assert not any("simulated" in lbl.lower() for lbl in labels), labels
    for a in fig.axes:
        assert a.get_xlim()[1] <= t[-1] + 1e-9, a.get_xlim()


class _Phase:
    def __init__(self, rate, t0=0.0):
        self.t0 = t0
        self.hr = [{"t_s": 0.01 * k, "rate_rad_s": float(x), "reaction_torque_nm": 0.001 * float(x),
                    "drive_torque_nm": 0.0} for k, x in enumerate(rate)]


def _line_keys(ax):
    return [(ln.get_linestyle(), ln.get_marker()) for ln in ax.get_lines() if not ln.get_label().startswith("_")]


def test_WAF_004_bench_reversal_cases_that_coincide_stay_apart(tmp_path, figures):
    from rwdither.tools import bench_plots as tb
    ramp = np.linspace(0.5, -2.0, 400)
    loops = {"uncompensated": _Phase(np.linspace(0.5, -0.5, 400)), "offset": _Phase(ramp),
             "offset_dither": _Phase(ramp)}
    cases = {k: {"stuck_s": 0.1} for k in loops}
    res = {"loop": loops, "metrics": {"cases": cases}}
    tb.figures(res, FLIGHT, argparse.Namespace(experiment="reversal"), tmp_path)
    fig = figures[-1]
    for ax in fig.axes:
        keys = _line_keys(ax)
        assert len(keys) == 3 and len(set(keys)) == 3, keys
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert any("offset_dither" in lbl and "identical to offset" in lbl for lbl in labels), labels


@pytest.fixture(scope="module")
def short_runs():
    from rwdither.harness.simulation import run
    names = ("uncompensated", "offset")
    return dict(zip(names, run([FLIGHT.with_case(k).with_overrides(SHORT) for k in names]), strict=True))


def test_WAF_005_identical_cases_both_visible_in_the_comparison(short_runs, tmp_path, figures):
    """A designed config flies its design as robust and as offset_dither: both are drawn, told apart."""
    from rwdither.tools import plots
    res = {"uncompensated": short_runs["uncompensated"], "robust": short_runs["offset"],
           "offset_dither": short_runs["offset"]}
    plots.comparison_figure(res, tmp_path / "c.png")
    fig = figures[-1]
    for ax, n in ((fig.axes[1], 2), (fig.axes[2], 3)):        # compensated roll error; every wheel rate
        keys = _line_keys(ax)
        assert len(keys) == n and len(set(keys)) == n, keys
        labels = ax.get_legend_handles_labels()[1]
        assert any(lbl.startswith("offset_dither") and "identical to robust" in lbl for lbl in labels), labels


PARAMS = ["wheel.alpha", "wheel.beta1_per_nm_rad", "wheel.beta2_nm", "wheel.viscous_nm_s_rad"]


def _mc_rows() -> list[dict]:
    from rwdither.tools import mc_plots
    rng = np.random.default_rng(3)
    draws = [{"wheel.alpha": rng.uniform(0.95, 0.999), "wheel.beta1_per_nm_rad": 12200 * rng.uniform(0.7, 1.3),
              "wheel.beta2_nm": 0.014 * rng.uniform(0.8, 1.2), "wheel.viscous_nm_s_rad": 0.009 * rng.uniform(0.8, 1.2),
              mc_plots.PEAK: rng.lognormal(1.0, 1.0)} for _ in range(100)]
    # the same design under two names (a designed config's robust and offset_dither)
    return [{"case": case, **d} for case in ("robust", "offset_dither") for d in draws]


def test_WAF_006_montecarlo_identical_cases_both_drawn_and_named(tmp_path, figures):
    from rwdither.tools import mc_plots
    mc_plots.cdf_figure(_mc_rows(), ["robust", "offset_dither"], tmp_path / "cdf.png")
    ax = figures[-1].axes[0]
    keys = _line_keys(ax)
    assert len(set(keys)) == 2, keys
    assert any("identical to robust" in lbl for lbl in ax.get_legend_handles_labels()[1])


def test_WAF_014_montecarlo_parameter_ticks_do_not_run_together(tmp_path, figures):
    from rwdither.tools import mc_plots
    mc_plots.param_figure(_mc_rows(), ["robust", "offset_dither"], PARAMS, tmp_path / "p.png")
    fig = figures[-1]
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    for a in fig.axes:
        if not a.get_visible():
            continue
        lo, hi = a.get_xlim()
        boxes = sorted((lbl.get_window_extent(r) for lbl in a.get_xticklabels()
                        if lbl.get_text() and lo <= lbl.get_position()[0] <= hi), key=lambda b: b.x0)
        assert len(boxes) >= 2, a.get_xlabel()
        for b0, b1 in zip(boxes, boxes[1:], strict=False):
            assert b1.x0 - b0.x1 >= 4.0, (a.get_xlabel(), [lbl.get_text() for lbl in a.get_xticklabels()])
    legend = fig.axes[0].get_legend_handles_labels()[1]
    assert any("identical to robust" in lbl for lbl in legend), legend


# --- the paper's column, sim's --log names ----------------------------------------------------------

def test_WAF_007_paper_column_only_for_the_papers_own_cases(tmp_path, capsys):
    from rwdither.tools.sim import paper_row
    assert paper_row("offset", FLIGHT.with_case("offset"))["peak_roll_error_arcsec"] == 3.6
    designed = config.load(str(REPO / "configs" / "robust.yaml"))
    assert paper_row("offset_dither", designed.with_case("offset_dither")) is None
    assert paper_row("offset", FLIGHT.with_case("offset").with_overrides({"wheel": {"beta2_nm": 0.016}})) is None
    rc, out, err = _run(capsys, "sim", REPO / "configs" / "robust.yaml", "--case", "offset_dither",
                        "--no-plots", "--no-logs", "--out", tmp_path)
    assert rc == 0, err
    row = next(ln for ln in out.splitlines() if ln.startswith("offset_dither"))
    assert row.split()[2] == "-" and row.split()[4] == "-" and "1.8" not in row, row


def test_WAF_008_sim_log_names_for_several_cases_keep_the_log_suffix(tmp_path):
    from rwdither.tools.sim import log_path_for
    a = argparse.Namespace(log=str(tmp_path / "run.log.csv"), no_logs=False)
    assert log_path_for(a, tmp_path, "offset", 2) == tmp_path / "run_offset.log.csv"
    assert log_path_for(a, tmp_path, "offset", 1) == tmp_path / "run.log.csv"
    a.log = str(tmp_path / "run.csv")
    assert log_path_for(a, tmp_path, "offset", 2) == tmp_path / "run_offset.csv"


# --- the bench's config sections ----------------------------------------------------------------------

@pytest.mark.parametrize("text", ["base: paper\n", "bench: {wheel_bus: can}\n",
                                  "bench: {wheel_bus: can}\ntorque_sensor: {port: /dev/null}\n"])
def test_WAF_009_bench_config_without_its_wheel_section_is_refused_by_name(tmp_path, capsys, text):
    p = tmp_path / "flight.yaml"
    p.write_text(text)
    rc, out, err = _run(capsys, "bench", p, "--out", tmp_path / "o")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, err
    assert "can: missing section" in lines[0] and "device error" not in lines[0]


# --- identify's sigma ---------------------------------------------------------------------------------

def test_WAF_010_identify_names_its_sigma_statistical(tmp_path, capsys):
    log = tmp_path / "coast.log.csv"
    rc, _, err = _run(capsys, "coastdown", "--duration", "25", "--no-sensitivity", "--log", log, "--out", tmp_path)
    assert rc == 0, err
    rc, out, err = _run(capsys, "identify", log, "--fit", "beta2,D", "--json")
    d = json.loads(out)
    assert rc == 0, err
    assert d["beta2_sigma_stat"] == d["beta2_sigma"] and d["beta2_sigma_stat"] > 0
    assert "statistical part" in d["sigma_stat_note"]
    rc, out, err = _run(capsys, "identify", log, "--fit", "beta2,D")
    head = next(ln for ln in out.splitlines() if ln.startswith("param"))
    assert "sigma_stat" in head and "1-sigma" not in head
    assert "statistical part of the error only" in out


# --- --help, --version, montecarlo's wall ----------------------------------------------------------------

@pytest.mark.parametrize("command", ["sweep", "coastdown", "bench", "design"])
def test_WAF_011_every_option_has_a_help_text(command):
    p = cli.build_parser([command])
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    missing = [a.option_strings or a.dest for a in sub.choices[command]._actions
               if not isinstance(a, argparse._HelpAction) and not a.help]
    assert missing == []


def test_WAF_012_version(capsys):
    from importlib.metadata import version
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"rwdither {version('rwdither')}"


def test_WAF_013_montecarlo_reports_the_start_up_beside_the_runs(tmp_path, capsys):
    rc, out, err = _run(capsys, "montecarlo", "--n", "1", "--case", "offset", "--workers", "0", "--no-plots",
                        "--set", "scenario.duration_s=200", "--json", "--out", tmp_path)
    assert rc == 0, err
    d = json.loads(out)
    assert d["startup_s"] >= 0.0 and d["total_wall_s"] == pytest.approx(d["startup_s"] + d["wall_s"])
    rc, out, err = _run(capsys, "montecarlo", "--n", "1", "--case", "offset", "--workers", "0", "--no-plots",
                        "--set", "scenario.duration_s=200", "--out", tmp_path)
    assert "cluster start-up" in out.splitlines()[0]

