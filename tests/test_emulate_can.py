"""``rwdither emulate`` (CAN) with a vendor EDS, its listen-only bus tap, and a second client.

Real time, two processes: the emulator (an SLCAN pty for the bench, a listen-only SLCAN tap)
and ``rwdither bench`` against it. A bus monitor on the tap sees the session and leaves it
alone; a monitor that opens the bench's own pty disturbs it: the bench reports the fault and
exits non-zero.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import can
import yaml
from emulator_proc import REPO, start_emulator, without_torque_sensor
from rwdither.drivers import cia402 as C
from rwdither.fsw.errors import ExitCode

NANOTEC = Path(REPO) / "tests" / "data" / "eds" / "nanotec_C5-E-2-09.eds"


def _rows(path: Path) -> int:
    try:
        return max(0, path.read_bytes().count(b"\n") - 3)
    except OSError:
        return 0


def _bench(cfg: Path, out: Path, duration: str) -> subprocess.Popen:
    # 3 rpm: a whole number of the Nanotec default velocity unit (1 rpm, 0x60A9)
    return subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg), "--experiment",
                             "reversal", "--duration", duration, "--rate", "0.3141593", "--json", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)


def _wait_running(b: subprocess.Popen, out: Path) -> None:
    end = time.monotonic() + 60
    while _rows(out / "bench_reversal_1.log.csv") < 3 and time.monotonic() < end and b.poll() is None:
        time.sleep(0.05)
    assert b.poll() is None, b.communicate()


def _monitor(path: str, seconds: float) -> set[int]:
    bus = can.Bus(interface="slcan", channel=path, bitrate=500_000)
    ids: set[int] = set()
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                m = bus.recv(0.1)
            except (can.CanError, ValueError):      # a second reader on the bench's pty gets torn lines
                break
            if m is not None:
                ids.add(m.arbitration_id)
    finally:
        bus.shutdown()
    return ids


def test_tap_shows_the_session_and_the_bench_runs_on(tmp_path):
    cfg = tmp_path / "bench.yaml"
    emu, lines = start_emulator(cfg, "--eds", str(NANOTEC), duration_s=120.0)
    without_torque_sensor(cfg)           # the bus is the subject
    tap = next(ln for ln in lines if ln.startswith("bus tap")).split(": ", 1)[1].split()[0]
    doc = yaml.safe_load(cfg.read_text())
    assert doc["can"]["eds"] == str(NANOTEC)            # the bench boots from the same dictionary
    out = tmp_path / "out"
    try:
        b = _bench(cfg, out, "3")
        _wait_running(b, out)
        ids = _monitor(tap, 1.0)
        stdout, stderr = b.communicate(timeout=180)
    finally:
        emu.terminate()
        emu.communicate(timeout=15)
    assert {C.COB_SYNC, C.COB_RPDO1 + 5, C.COB_TPDO1 + 5} <= ids
    assert b.returncode == 0, stderr
    assert json.loads(stdout)["faults"] == 0


def test_a_monitor_on_the_bench_pty_is_reported_and_exits_nonzero(tmp_path):
    cfg = tmp_path / "bench.yaml"
    emu, _ = start_emulator(cfg, duration_s=120.0)
    without_torque_sensor(cfg)
    port = yaml.safe_load(cfg.read_text())["can"]["channel"]
    out = tmp_path / "out"
    try:
        b = _bench(cfg, out, "20")
        _wait_running(b, out)
        _monitor(port, 1.5)
        stdout, stderr = b.communicate(timeout=180)
    finally:
        emu.terminate()
        emu_out, _ = emu.communicate(timeout=15)
    assert b.returncode in (ExitCode.DEVICE_ERROR, ExitCode.FAULT), stderr
    assert "Traceback" not in stderr and "Exception in thread" not in stderr, stderr
    assert any("device lost" in ln or "ended in a fault" in ln for ln in stderr.splitlines()), stderr
    assert "second client" in emu_out


def test_emulate_with_a_bad_eds_is_one_line_exit_2_before_any_bus(tmp_path):
    """``rwdither emulate --eds FILE``: a malformed or incomplete EDS is one line naming the file and
    what is wrong, exit 2; no pty is opened (nothing is printed on stdout)."""
    text = Path(C.default_eds_path()).read_text()
    for name, body, expect in (("empty.eds", "", "the file is empty"),
                               ("dup.eds", text + "\n[1000]\nParameterName=x\n", "section [1000] appears twice"),
                               ("no6040.eds", text.replace("[6040]", "[5FFF]"), "lacks 0x6040 (controlword)")):
        eds = tmp_path / name
        eds.write_text(body)
        r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--eds", str(eds), "--duration",
                            "0.5"], capture_output=True, text=True, cwd=REPO, timeout=120)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == ExitCode.BAD_INPUT, r.stderr
        assert len(lines) == 1 and str(eds) in lines[0] and expect in lines[0], r.stderr
        assert r.stdout == ""
