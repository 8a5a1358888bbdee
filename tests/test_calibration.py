"""Torque-sensor calibration at the bench (analysis.calibration, harness.calibration): tare, sign and
scale check.

The bench runs go through ``rwdither bench`` against the in-process emulators (lockstep), with the
simulated sensor made to report ``gain * T_r + offset`` (``EmulatedRig(sensor_gain=...,
sensor_offset_nm=...)``). The shortest experiment (a 1 s dither sweep) follows the calibration;
a failed check ends the session before it.
"""
from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rwdither.analysis import calibration as acal
from rwdither.fsw.interfaces import SampleStatus, TorqueSample
from rwdither.ground.logs import read_log
from rwdither.harness import calibration as cal
from rwdither.harness.bench import EmulatedRig
from rwdither.tools import bench as tools_bench
from rwdither.tools.cli import main

J = 0.043


def _bench(monkeypatch, tmp_path, bus, *extra, **rig_kw):
    monkeypatch.setattr(tools_bench, "EmulatedRig", functools.partial(EmulatedRig, **rig_kw))
    return main(["bench", "--emulated", bus, "--experiment", "dither-sweep", "--duration", "1",
                 "--out", str(tmp_path), *extra])


# --- the bench: a wrong sensor stops the session, a good one is tared -----------------------------

def test_CAL_000_no_calibration_skips_it_and_says_so(monkeypatch, tmp_path, capsys):
    """--no-calibration: a reversed sensor is not caught (the user took that on), one line says the
    sensor is uncalibrated, no calibration phase runs or logs, and the logs' meta records the skip."""
    rc = _bench(monkeypatch, tmp_path, "can", "--no-calibration", "--json", sensor_gain=-1.0)
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "torque sensor not calibrated (--no-calibration)" in cap.err
    d = json.loads(cap.out)
    assert d["calibration"] is None
    assert not list(tmp_path.glob("bench_calibration_*"))
    logs = [p for p in d["logs"] if p.endswith(".log.csv")]
    assert logs and all(read_log(p).meta["calibration"] == {"skipped": True} for p in logs)


@pytest.mark.parametrize("bus", ["can", "serial"])
@pytest.mark.parametrize("gain,words", [(-1.0, "sign is reversed"), (10.0, "its scale is wrong")])
def test_CAL_001_reversed_or_10x_sensor_stops_the_bench(monkeypatch, tmp_path, capsys, bus, gain, words):
    rc = _bench(monkeypatch, tmp_path, bus, sensor_gain=gain)
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("rwdither bench:")]
    assert rc == 2, cap.err
    assert len(lines) == 1 and words in lines[0] and "torque_sensor.scale" in lines[0]
    # the gain it measured is the one built in (the sensor's overrange samples left out)
    got = float(lines[0].split(" reads ")[1].split(" ")[0])
    assert got == pytest.approx(gain, rel=0.05)
    assert cap.out == ""                     # no experiment ran, no result printed
    assert not list(tmp_path.glob("bench_dither-sweep_0.log.csv"))
    assert (tmp_path / "bench_calibration_2.hr.csv").exists()      # the check's phases logged


@pytest.mark.parametrize("bus", ["can", "serial"])
def test_CAL_002_good_sensor_passes_with_its_tare_logged_and_applied(monkeypatch, tmp_path, capsys, bus):
    offset, noise = 0.02, 1e-3
    rc = _bench(monkeypatch, tmp_path, bus, "--json", sensor_offset_nm=offset, sensor_noise_nm=noise)
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["faults"] == 0
    c = d["calibration"]
    n = c["tare"]["samples"]
    assert n == (100 if bus == "can" else 50)
    # the tare is the offset within 4 standard errors; its spread is the sensor's noise
    assert abs(c["tare"]["offset_nm"] - offset) < 4 * noise / math.sqrt(n)
    assert c["tare"]["spread_nm"] == pytest.approx(noise, rel=0.3)
    assert c["sensor_gain"]["gain"] == pytest.approx(1.0, abs=0.05)
    assert [p["phase"] for p in c["phases"]] == ["calibration tare", "calibration spin-up", "calibration stop"]
    assert [p["log"] for p in c["phases"]] == [str(tmp_path / f"bench_calibration_{n}.log.csv")
                                               for n in range(3)]
    assert read_log(c["phases"][0]["log"]).n_records == 5                    # 1 s at 5 Hz
    assert not any(p["phase"].startswith("calibration") for p in d["phases"])  # the experiment's own
    # the measurement phases log the calibration in their meta and see the tared torque: the same
    # session with a sensor without offset (the same noise) reads the same torque, sample for sample
    # (within the float32 rounding of the sensor's frame, against the 0.02 N-m offset)
    log = read_log(d["log"])
    assert log.meta["calibration"]["tare"] == c["tare"]
    hr = read_log(d["phases"][0]["hr"])["reaction_torque_nm"]
    (tmp_path / "zero").mkdir()
    assert _bench(monkeypatch, tmp_path / "zero", bus, sensor_offset_nm=0.0, sensor_noise_nm=noise) == 0
    out = capsys.readouterr().out
    hr0 = read_log(tmp_path / "zero" / "bench_dither-sweep_0.hr.csv")["reaction_torque_nm"]
    assert hr.size == hr0.size and np.max(np.abs(hr - hr0)) < 1e-6
    # the text table prints the tare and its spread
    assert "sensor_tare_nm" in out and "sensor_tare_spread_nm" in out and f"({n} samples" in out


# --- the parts ------------------------------------------------------------------------------------

class _Sensor:
    def __init__(self, samples):
        self.samples = list(samples)
        self.fault = None

    def read_torque(self):
        return self.samples.pop(0) if self.samples else None


def test_CAL_003_tared_sensor_subtracts_ok_readings_and_records_distinct_samples():
    s = cal.TaredSensor(_Sensor([TorqueSample(0.0, 0.5, 1), TorqueSample(0.01, 0.5, 1),
                                 TorqueSample(0.02, 0.7, 2, SampleStatus.ERROR),
                                 TorqueSample(0.03, 0.25, 3)]))
    s.recording = True
    assert s.read_torque().torque_nm == 0.5
    s.offset_nm = 0.25
    assert s.read_torque().torque_nm == 0.25          # same seq: served, not recorded again
    assert s.read_torque().torque_nm == 0.7           # not OK: passed through untouched
    assert s.read_torque().torque_nm == 0.0
    assert s.read_torque() is None
    assert s.fault is None                             # other attributes are the sensor's
    assert len(s.samples) == 3 and math.isnan(s.samples[1][1])


def test_CAL_004_tare_refuses_a_moving_wheel_a_silent_or_faulted_sensor():
    samples = [(0.01 * k, 0.003 + 1e-4 * (-1) ** k) for k in range(50)]
    t = acal.measure_tare(samples, np.zeros(50))
    assert t.offset_nm == pytest.approx(0.003) and t.samples == 50 and t.duration_s == pytest.approx(0.49)
    assert t.spread_nm == pytest.approx(1e-4, rel=0.02)
    with pytest.raises(acal.CalibrationError, match="not at rest"):
        acal.measure_tare(samples, np.full(50, 0.2))
    with pytest.raises(acal.CalibrationError, match="not streaming"):
        acal.measure_tare(samples[:3])
    with pytest.raises(acal.CalibrationError, match="not OK"):
        acal.measure_tare(samples + [(0.5, math.nan)])


def _spin(n=400, dt=0.01, seed=0, noise=0.0):
    """A wheel under a piecewise-constant torque history: rate and the true reaction torque."""
    rng = np.random.default_rng(seed)
    tq = np.repeat(rng.uniform(-0.3, 0.3, n // 20 + 1), 20)[:n]        # held for 0.2 s each
    t = np.arange(n + 1) * dt
    w = np.r_[0.0, np.cumsum(-tq * dt / J)]                           # T_r = -J dw/dt, exact
    # the sensor samples the torque acting over the interval that ends at each sample
    tr = np.r_[tq[0], tq] + noise * rng.standard_normal(n + 1)
    return t, w, tr


def test_CAL_005_gain_messages_name_the_key():
    t, w, tr = _spin()
    g = acal.torque_balance_gain(t, w, tr, J)
    assert g is not None and g.gain == pytest.approx(1.0, abs=0.03)
    assert acal.check_gain(g, "test", J) is g
    for k, words in ((-1.0, "sign is reversed"), (10.0, "scale is wrong"), (0.1, "scale is wrong")):
        gk = acal.torque_balance_gain(t, w, k * tr, J)
        with pytest.raises(acal.CalibrationError, match=words) as e:
            acal.check_gain(gk, "test", J, "torque_sensor.modbus.scale")
        msg = str(e.value)
        assert "fix torque_sensor.modbus.scale" in msg and "\n" not in msg
        if k > 0:
            assert float(msg.split("divide it by ")[1].split(")")[0]) == pytest.approx(k, rel=0.03)
    # a wheel that never moves: no check possible
    assert acal.torque_balance_gain(t, np.zeros_like(w), 1e-3 * np.sin(t), J) is None


@settings(max_examples=60, deadline=None)
@given(gain=st.floats(-20.0, 20.0).filter(lambda g: abs(g) > 0.05), seed=st.integers(0, 2**16),
       offset_samples=st.integers(0, 30))
def test_CAL_006_gain_recovers_any_scale_property(gain, seed, offset_samples):
    """For any torque history and any sensor gain the windowed momentum balance gives the gain
    back within the half-sample alignment error of the windows (5 %), wherever the record starts."""
    t, w, tr = _spin(seed=seed)
    s = slice(offset_samples, None)
    g = acal.torque_balance_gain(t[s], w[s], gain * tr[s], J)
    assert g is not None and g.gain == pytest.approx(gain, rel=0.05)
