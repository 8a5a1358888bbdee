"""Stop signals to real processes: ``rwdither bench`` in real time against the ``rwdither emulate``
process (CiA 402 drive behind an SLCAN adapter on a pty), and ``rwdither sim``.

SIGINT, SIGTERM and SIGHUP each end the bench the same way: zero torque then disable are the last
torque frames on the wire (the raw CAN log the bench writes is the wire record), every log is whole,
one line on stderr, and the exit code is 128 + the signal's number (130, 143, 129; fsw.errors.ExitCode).
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from emulator_proc import REPO, start_emulator, without_torque_sensor
from rwdither.drivers import cia402 as C
from rwdither.fsw.errors import ExitCode
from rwdither.fsw.telemetry.log import read_log

CODES = {signal.SIGINT: ExitCode.INTERRUPTED, signal.SIGTERM: ExitCode.TERMINATED, signal.SIGHUP: ExitCode.HANGUP}


def _rows(path: Path) -> int:
    try:
        return max(0, path.read_bytes().count(b"\n") - 3)
    except OSError:
        return 0


def _wait_rows(proc, path: Path, n: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if _rows(path) >= n:
            return
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"ended early ({proc.returncode}):\n{out}\n{err}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"no {n} records in {path} within {timeout_s} s")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=lambda s: s.name)
def test_bench_stop_signal_zero_torque_then_disable(tmp_path, sig):
    cfg = tmp_path / "bench.yaml"
    emu, _ = start_emulator(cfg, duration_s=90.0)
    without_torque_sensor(cfg)           # the signal's handling is the subject, not the sensor
    out = tmp_path / "out"
    try:
        bench = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg), "--experiment",
                                  "coastdown", "--duration", "60", "--out", str(out)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        _wait_rows(bench, out / "bench_coastdown_0.log.csv", 3)      # spinning up, torque on the wire
        bench.send_signal(sig)
        stdout, stderr = bench.communicate(timeout=30)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=15)
    assert bench.returncode == CODES[sig], stderr
    # the progress lines (every 5 s off a terminal: the calibration comes first) aside, one line
    lines = [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("bench coastdown: ")]
    assert len(lines) == 1 and f"({sig.name})" in lines[0] and "torque zeroed, drive disabled" in lines[0], stderr
    assert "Traceback" not in stderr
    # the logs are whole: every row complete, the event log beside it
    for p in sorted(out.glob("bench_coastdown_*.log.csv")) + sorted(out.glob("bench_coastdown_*.hr.csv")):
        ld = read_log(p, allow_truncated=False)
        assert not ld.truncated
    assert read_log(out / "bench_coastdown_0.log.csv").n_records >= 3
    # the wire: the last RPDO1 frames are zero torque (power stage on), then disable operation, zero
    rpdo = [C.decode_rpdo1(bytes(m.data)) for m in can.ASCReader(str(out / "bench_can.asc"))
            if m.arbitration_id == C.COB_RPDO1 + 5 and not m.is_rx]
    assert len(rpdo) > 3
    assert rpdo[-2:] == [(C.CW_ENABLE_OPERATION, 0), (C.CW_DISABLE_OPERATION, 0)], rpdo[-5:]
    assert any(tq != 0 for _, tq in rpdo[:-2])          # it was driving the wheel when the signal came


def test_sim_sigterm_one_line_and_whole_logs(tmp_path):
    out = tmp_path / "out"
    sim = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "sim", "--case", "uncompensated",
                            "--no-plots", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, cwd=REPO)
    _wait_rows(sim, out / "uncompensated.log.csv", 20)
    sim.send_signal(signal.SIGTERM)
    _, stderr = sim.communicate(timeout=30)
    assert sim.returncode == ExitCode.TERMINATED, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip() and "% (" not in ln]     # progress lines aside
    assert len(lines) == 1 and "stopped (SIGTERM)" in lines[0], stderr
    ld = read_log(out / "uncompensated.log.csv", allow_truncated=False)
    assert ld.n_records >= 20 and not ld.truncated
    assert (out / "uncompensated.events.csv").exists()
