"""Bench sessions against the in-process emulators (lockstep, simulated clock), over CAN and serial.

Tolerances are stated per test; the emulated wheel is the same Dahl model as the simulation, so the
differences come from the bench's own parts: the 100 Hz (CAN) / 50 Hz (serial) drive cycle, the drive's
velocity resolution re-quantized to the 12-bit tach, and the torque sensor's sampling of T_r.
"""
import argparse
import json

import pytest

from fsw import config
from fsw.interfaces import Mode
from tools import bench
from tools.runner import run

FLIGHT = config.load()


def args(**kw):
    d = {"duration": None, "rate": 0.5, "start": 700.0}
    d.update(kw)
    return argparse.Namespace(**d)


def rig(bus):
    r = bench.EmulatedRig(FLIGHT, bus)
    r.start()
    return r


@pytest.fixture(scope="module")
def sim_ref():
    c = FLIGHT
    out = {}
    for case in ("uncompensated", "offset_dither"):
        out[case] = run(c.with_case(case).with_overrides({"scenario": {"duration_s": 840.0}}))[0].metrics
    return out


@pytest.mark.parametrize("bus", ["can", "serial"])
@pytest.mark.parametrize("case", ["uncompensated", "offset_dither"])
def test_HIL_001_zero_crossing_matches_simulation(bus, case, sim_ref):
    """The spacecraft around the emulated bench wheel reproduces rwdither sim: peak roll error within
    10 % and stuck time within 3 s (REQ HIL-003)."""
    r = rig(bus)
    try:
        res = bench.experiment_zero_crossing(r, FLIGHT, args(duration=120.0 if case == "uncompensated" else 90.0),
                                             None, case, "sensor")
    finally:
        r.close()
    m, ref = res["metrics"], sim_ref[case]
    assert m["crossed"]
    assert m["peak_roll_error_arcsec"] == pytest.approx(ref["peak_roll_error_arcsec"], rel=0.10)
    assert abs(m["stuck_s"] - ref["stuck_s"]) <= 3.0
    assert m["faults"] == 0


@pytest.fixture(scope="module")
def reversals():
    out = {}
    for bus in ("can", "serial"):
        r = rig(bus)
        try:
            out[bus] = bench.experiment_reversal(r, FLIGHT, args(duration=25.0), None)["metrics"]
        finally:
            r.close()
    return out


@pytest.mark.parametrize("bus", ["can", "serial"])
def test_BEN_001_reversal_sticks_without_compensation_only(bus, reversals):
    c = reversals[bus]["cases"]
    assert c["uncompensated"]["stuck_s"] > 3.0
    assert c["offset"]["stuck_s"] < 1.0 and c["offset_dither"]["stuck_s"] < 1.0
    for v in c.values():
        assert v["min_rate_rad_s"] < -0.1        # every case went through zero
        assert v["faults"] == 0


def test_BEN_002_serial_and_can_backends_agree(reversals):
    """Same wheel, same experiment, either bus: stuck times within 1.5 s (the buses' cycle rates differ)."""
    for case in bench.REVERSAL_CASES:
        a = reversals["can"]["cases"][case]["stuck_s"]
        b = reversals["serial"]["cases"][case]["stuck_s"]
        assert abs(a - b) <= 1.5, case


def test_BEN_003_coastdown_rings_at_the_rest_frequency():
    r = rig("can")
    try:
        m = bench.experiment_coastdown(r, FLIGHT, args(rate=10.0, duration=30.0), None)["metrics"]
    finally:
        r.close()
    assert m["damped_freq_rad_s"] == pytest.approx(7.41, rel=0.02)
    assert m["decay_s"] == pytest.approx(8.4, abs=1.0)


def test_BEN_004_dither_sweep_relay_at_low_and_under_half_at_high_frequency():
    r = rig("serial")
    try:
        rows = bench.experiment_dither_sweep(r, FLIGHT, args(duration=25.0), None)["metrics"]["sweep"]
    finally:
        r.close()
    b2 = FLIGHT.wheel.beta2_nm
    assert rows[0]["peak_friction_nm"] == pytest.approx(b2, rel=0.1)
    assert rows[-1]["peak_friction_nm"] < 0.5 * b2


def test_BEN_005_drive_fault_puts_flight_code_in_safe_with_zero_torque():
    r = rig("can")
    try:
        loop = bench.BenchLoop(r, bench._phase_config(FLIGHT, "offset_dither"))
        loop.run(1.0, lambda t, w: 0.05)
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        r.drive.enter_fault(0x2310)
        loop.run(1.0, lambda t, w: 0.05)
        assert loop.fsw.mode == Mode.SAFE
        assert loop.last_cmd.torque_nm == 0.0 and not loop.last_cmd.enable
        assert r.drive.applied_torque_nm == 0.0
        assert loop.faults >= 1
    finally:
        r.close()


def test_BEN_006_cli_json_contract(tmp_path, capsys):
    from tools.cli import main
    rc = main(["bench", "--emulated", "serial", "--experiment", "coastdown", "--duration", "25",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert {"cycles", "faults", "damped_freq_rad_s"} <= set(d)
    assert d["cycles"] > 0 and d["faults"] == 0
    assert list(tmp_path.glob("bench_coastdown_0.log.csv")) and list(tmp_path.glob("bench_coastdown_0.hr.csv"))
    rc = main(["bench", "--emulated", "can", "--experiment", "reversal", "--duration", "15", "--rate", "0.4",
               "--out", str(tmp_path), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and {"cycles", "faults", "stuck_s"} <= set(d)


def test_BEN_007_bench_config_errors_named(tmp_path, capsys):
    from tools.cli import main
    p = tmp_path / "b.yaml"
    p.write_text("bench: {wheel_bus: usb}\n")
    assert main(["bench", str(p)]) == 2
    assert "bench.wheel_bus: must be one of" in capsys.readouterr().err
    p.write_text("bench: {wheel_bus: serial}\n")
    assert main(["bench", str(p)]) == 2
    assert "serial_wheel: missing section" in capsys.readouterr().err


def test_BEN_008_bench_log_replays_bit_for_bit(tmp_path, capsys):
    """A bench session's telemetry log, replayed through the flight code, gives zero differences."""
    from tools.cli import main
    assert main(["bench", "--emulated", "can", "--experiment", "reversal", "--duration", "10",
                 "--out", str(tmp_path), "--json"]) == 0
    capsys.readouterr()
    logs = sorted(tmp_path.glob("bench_reversal_*.log.csv"))
    assert len(logs) == 6            # per case: the spin-up phase and the ramp phase
    for lp in logs:
        rc = main(["replay", str(lp), "--diff", "--json", "--out", str(tmp_path / "r")])
        d = json.loads(capsys.readouterr().out)
        assert rc == 0 and d["differences"] == 0 and d["cycles"] > 0, lp.name


def test_BEN_009_ctrl_c_zero_torque_disable_logs_flushed(tmp_path, monkeypatch, capsys):
    """Ctrl-C mid-experiment: exit 130, the drive ends with zero torque and disabled, every record
    written so far is in the log."""
    from fsw.telemetry.log import read_log
    from tools.cli import main
    seen = {}

    def interrupted(rig, flight, args, prog):
        loop = bench.BenchLoop(rig, bench._phase_config(flight, "offset"))
        loop.run(2.0, lambda t, w: 0.05)
        seen["rig"], seen["n"] = rig, len(loop.records)
        raise KeyboardInterrupt
    monkeypatch.setattr(bench, "experiment_coastdown", interrupted)
    assert main(["bench", "--emulated", "can", "--experiment", "coastdown", "--out", str(tmp_path)]) == 130
    assert "interrupted" in capsys.readouterr().err
    drive = seen["rig"].drive
    assert drive.applied_torque_nm == 0.0 and drive.state.name != "OPERATION_ENABLED"
    log = read_log(tmp_path / "bench_coastdown_0.log.csv")
    assert log.n_records == seen["n"] > 0 and not log.truncated


def test_BEN_010_silent_torque_sensor_ends_in_zero_torque_garbage_survived():
    """Garbage on the sensor line is counted and survived; a sensor that goes silent is a fault within
    SENSOR_SILENT_CYCLES + 1 control cycles, and the flight code ends in SAFE with zero torque."""
    r = rig("can")
    try:
        loop = bench.BenchLoop(r, bench._phase_config(FLIGHT, "offset"))
        loop.run(1.0, lambda t, w: 0.02)
        r.sensor_device.inject_garbage(500)
        loop.run(1.0, lambda t, w: 0.02)
        assert r.sensor.counters["garbage_bytes"] > 0
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        n0 = len(loop.records)
        r.sensor_device.go_silent()
        loop.run(2.0, lambda t, w: 0.02)
        safe_at = next(i for i, rec in enumerate(loop.records[n0:]) if rec["mode"] == int(Mode.SAFE))
        assert safe_at <= bench.BenchLoop.SENSOR_SILENT_CYCLES + 1
        assert loop.last_cmd.torque_nm == 0.0 and not loop.last_cmd.enable
        assert r.drive.applied_torque_nm == 0.0
    finally:
        r.close()


def test_HIL_002_vehicle_driven_by_the_drive_rate_matches_simulation(sim_ref):
    """hil_torque_source drive_rate (-J dw/dt of the drive's reported rate) also reproduces rwdither sim
    (10 % / 3 s); the drive's reported motor torque alone does not, since it leaves out the bearing
    friction the vehicle feels (documented in docs/bench.md)."""
    out = {}
    for src in ("drive_rate", "drive"):
        r = rig("can")
        try:
            out[src] = bench.experiment_zero_crossing(r, FLIGHT, args(duration=120.0), None, "uncompensated",
                                                      src)["metrics"]
        finally:
            r.close()
    ref = sim_ref["uncompensated"]
    assert out["drive_rate"]["peak_roll_error_arcsec"] == pytest.approx(ref["peak_roll_error_arcsec"], rel=0.10)
    assert abs(out["drive_rate"]["stuck_s"] - ref["stuck_s"]) <= 3.0
    assert abs(out["drive"]["peak_roll_error_arcsec"] - ref["peak_roll_error_arcsec"]) > 0.2 * ref["peak_roll_error_arcsec"]
