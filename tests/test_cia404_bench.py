"""The CiA 404 torque sensor on the bench: the HIL zero-crossing with the sensor node beside the
emulated drive (in-process, lockstep), and ``rwdither emulate``'s CAN bus with the node on it,
reached by ``RealRig`` from the written config over the SLCAN pty.

Tolerance of the zero-crossing (C404-010): peak roll error within 5 % of ``rwdither sim`` and stuck
time within 3 s. The bench's own parts (100 Hz drive cycle, velocity re-quantized to the tach word)
give the native sensor +1.9 % (4.76 vs 4.67 arcsec); the CiA 404 default PV (0x9130 INTEGER32, 3
decimal digits of mN-m: 1 uN-m per count) moves the 300 s result by a further +0.6 % (4.79 arcsec;
a REAL32 PV gives the native sensor's 4.76 exactly); the 90 s run here has the same peak (the
crossing is 39 s after the hand-over). 5 % is that 2.6 % with a margin of about 2, and half the 10 %
that HIL-003 allows the native sensor.
"""
from __future__ import annotations

import argparse
import threading
import time

import pytest
import yaml
from rwdither.fsw import config
from rwdither.harness import bench
from rwdither.harness.simulation import run

FLIGHT = config.load()


def test_C404_010_zero_crossing_with_the_cia404_sensor_matches_simulation():
    ref = run(FLIGHT.with_case("offset_dither").with_overrides({"scenario": {"duration_s": 840.0}}))[0].metrics
    r = bench.EmulatedRig(FLIGHT, "can", sensor_kind="cia404")
    r.start()
    try:
        res = bench.experiment_zero_crossing(r, FLIGHT, argparse.Namespace(duration=90.0, rate=0.5, start=700.0),
                                             None, "offset_dither", "sensor")
    finally:
        r.close()
    m = res["metrics"]
    assert m["crossed"] and m["faults"] == 0
    assert m["peak_roll_error_arcsec"] == pytest.approx(ref["peak_roll_error_arcsec"], rel=0.05)
    assert abs(m["stuck_s"] - ref["stuck_s"]) <= 3.0
    c = r.sensor.counters
    assert c["frames"] >= 9000 and c["malformed"] == 0 and c["timeouts"] == 0 and c["status_errors"] == 0
    assert r.backend.counters["unexpected"] == 0


def test_C404_011_emulate_puts_the_node_on_the_can_bus_and_realrig_reads_it(tmp_path):
    """``rwdither emulate --sensor cia404``: the written config's torque_sensor section is the node's,
    and a real-time RealRig built from that config boots it over the SLCAN pty and reads its TPDOs."""
    from rwdither.harness import emulate
    cfg = tmp_path / "bench.yaml"
    seen: dict = {}

    def master() -> None:
        end = time.monotonic() + 20.0
        while not cfg.exists() and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.2)
        try:
            b = bench.load_bench(str(cfg))
            rig = bench.RealRig(b, tmp_path)
            rig.start()
            try:
                samples = []
                t_end = time.monotonic() + 1.0
                while time.monotonic() < t_end:
                    s = rig.sensor.read_torque()
                    if s is not None:
                        samples.append(s)
                    time.sleep(0.01)
                seen.update(samples=len(samples), fault=rig.sensor.fault, counters=dict(rig.sensor.counters),
                            wheel_fault=rig.backend.fault, unexpected=rig.backend.counters["unexpected"],
                            scale=rig.sensor.scale_nm_per_count)
            finally:
                rig.close()
        except Exception as e:  # noqa: BLE001 - reported to the test below
            seen["error"] = repr(e)

    th = threading.Thread(target=master, daemon=True)
    th.start()
    args = argparse.Namespace(config=None, set=[], wheel_bus="can", node_id=5, cycle_hz=100.0, rate_rpm=0.0,
                              baudrate=None, fault=[], write_config=str(cfg), duration=6.0, verbose=False,
                              sensor="cia404")
    assert emulate.run(args) == 0
    th.join(timeout=15.0)
    doc = yaml.safe_load(cfg.read_text())
    assert doc["torque_sensor"]["kind"] == "cia404" and doc["torque_sensor"]["node_id"] == 6
    assert "port" not in doc["torque_sensor"]
    assert "error" not in seen, seen
    assert seen["scale"] == pytest.approx(1e-6)
    assert seen["samples"] >= 20 and seen["counters"]["malformed"] == 0, seen
    assert seen["fault"] is None and seen["wheel_fault"] is None and seen["unexpected"] == 0, seen


def test_C404_012_a_raw_can_log_with_the_sensor_on_the_bus_replays_with_other_node(tmp_path):
    """The bench's raw CAN log holds the sensor node's frames (TPDO each SYNC, heartbeat) beside the
    drive's. Replayed as the drive's alone they are unexpected frames (over 50 a second: a fault);
    ``--other-node 6`` names the sensor node, whose frames are then counted apart and the drive's
    replay has no unexpected frame and no fault."""
    import json
    import subprocess
    import sys
    out = tmp_path / "b"
    r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", "--emulated", "can", "--sensor",
                        "cia404", "--experiment", "reversal", "--duration", "1", "--rate", "0.1", "--json",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    log = out / "bench_can.asc"
    assert log.exists()

    def replay(*extra):
        p = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "replay", str(log), "--json", *extra],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-2000:]
        return json.loads(p.stdout)

    alone = replay()
    assert alone["decoded"]["unexpected"] > 50 and alone["decoded"]["other_nodes"] == 0
    assert alone["drive_fault"] == "unexpected_frames"
    shared = replay("--other-node", "6")
    assert shared["decoded"]["unexpected"] == 0 and shared["decoded"]["other_nodes"] > 50
    assert shared["drive_fault"] is None and shared["decoded"]["tpdo1"] > 0
