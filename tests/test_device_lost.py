"""A device lost mid-run: the ``rwdither emulate`` process killed while ``rwdither bench --experiment
reversal`` runs against it in real time (CAN over the SLCAN pty, and the NSP serial wheel).

The experiment ends at the latched backend fault: no phase starts against the dead device, the
metrics are marked not measured, stderr has one "device lost" line among a handful of (throttled)
warnings and no traceback, and the exit code is DEVICE_ERROR (3). A lockstep run shows the same
for a wheel that stops answering (every request dropped from a given time).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from emulator_proc import REPO, start_emulator, without_torque_sensor
from rwdither.fsw import config
from rwdither.fsw.errors import ExitCode
from rwdither.fsw.interfaces import Mode
from rwdither.ground.logs import read_log
from rwdither.harness import bench
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec


def _rows(path: Path) -> int:
    try:
        return max(0, path.read_bytes().count(b"\n") - 3)
    except OSError:
        return 0


@pytest.mark.parametrize("bus", ["can", "serial"])
def test_emulator_killed_mid_reversal_ends_the_experiment(tmp_path, bus):
    cfg = tmp_path / "bench.yaml"
    emu, _ = start_emulator(cfg, "--wheel-bus", bus, duration_s=120.0)
    without_torque_sensor(cfg)           # the lost wheel is the subject
    out = tmp_path / "out"
    try:
        b = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg), "--experiment",
                              "reversal", "--duration", "20", "--json", "--out", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        end = time.monotonic() + 60
        while _rows(out / "bench_reversal_1.log.csv") < 3 and time.monotonic() < end and b.poll() is None:
            time.sleep(0.05)                           # the first ramp is under way
        assert b.poll() is None, b.communicate()
    finally:
        emu.kill()
        emu.communicate(timeout=15)
    stdout, stderr = b.communicate(timeout=120)
    assert b.returncode == ExitCode.DEVICE_ERROR, stderr
    assert "Traceback" not in stderr and "Exception in thread" not in stderr, stderr
    lines = stderr.splitlines()
    lost = [ln for ln in lines if "device lost" in ln]
    assert len(lost) == 1 and "ramp uncompensated" in lost[0], stderr
    assert len(lines) < 30, stderr                        # warnings throttled, not one per cycle
    m = json.loads(stdout)
    assert m["measured"] is False and m["backend_fault"] in bench.LOST_FAULTS
    for name, c in m["cases"].items():
        assert c["measured"] is False and c["stuck_s"] is None and c["crossing_s"] is None, (name, c)
    # no phase after the one the device was lost in: spin-up and the first ramp only
    assert sorted(p.name for p in out.glob("bench_reversal_*.log.csv")) == ["bench_reversal_0.log.csv",
                                                                         "bench_reversal_1.log.csv"]
    d = read_log(out / "bench_reversal_1.log.csv", allow_truncated=False)
    assert d["mode"][-1] == int(Mode.SAFE) and d["cmd_torque_nm_0"][-1] == 0.0 and d["enable_0"][-1] == 0


def test_lockstep_wheel_silent_mid_ramp_ends_the_experiment(tmp_path):
    flight = config.load()
    rig = bench.EmulatedRig(flight, "serial")
    rig.log_files_for = bench.default_log_paths(tmp_path, "reversal")
    rig.start()
    try:
        rig.device.inject(FaultSpec(FaultKind.DROP, start_s=6.0))       # during the first ramp
        res = bench.experiment_reversal(rig, flight, argparse.Namespace(duration=8.0, rate=0.5), None)
    finally:
        rig.close()
        for lp in rig.loops or []:
            lp.close_logs()
    m = res["metrics"]
    assert res["backend_fault"] == "silent" and m["measured"] is False
    assert [lp.phase for lp in rig.loops] == ["spin-up uncompensated", "ramp uncompensated"]
    ramp = rig.loops[1]
    assert ramp.backend_fault == "silent" and ramp.fsw.mode == Mode.SAFE
    assert ramp.t() < 6.0 + 8.0                           # ended at the fault, not at the ramp's end
    assert m["cases"]["offset"] == {"cycles": 0, "faults": 0, "stuck_s": None, "crossing_s": None,
                                    "min_rate_rad_s": None, "max_rate_rad_s": None, "measured": False,
                                    "backend_fault": "silent"}


def test_warnings_are_throttled():
    import io
    import logging
    s = io.StringIO()
    h = bench.ThrottledStderr(first=3, stream=s)
    lg = logging.getLogger("rwdither.test.throttle")
    lg.addHandler(h)
    lg.propagate = False
    try:
        for k in range(4000):
            lg.warning("I/O error %d", k)
        lg.warning("another kind")
    finally:
        lg.removeHandler(h)
    lines = s.getvalue().splitlines()
    assert lines[:3] == ["I/O error 0", "I/O error 1", "I/O error 2"]
    assert [ln.split(" (x")[1] for ln in lines[3:-1]] == ["10; like messages throttled)",
                                                        "100; like messages throttled)",
                                                        "1000; like messages throttled)"]
    assert lines[-1] == "another kind" and h.suppressed == 4000 - 6
