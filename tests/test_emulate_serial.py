"""``rwdither emulate --wheel-bus serial`` as its own process: a real-time bench over the NSP pty,
``--baudrate`` in the byte timing and the written config, ``--fault`` detected by the backend, and
one clear message (exit 2) for a bad option."""
from __future__ import annotations

import ast
import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from emulator_proc import REPO, start_emulator
from rwdither.drivers.nsp import NspTable, encode_packet
from rwdither.drivers.nsp_wheel import SerialWheelParams
from rwdither.fsw.interfaces import Mode
from rwdither.ground.logs import read_log
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec
from rwdither.tools.cli import main
from rwdither.tools.emulate import bench_config, describe_fault, parse_fault, serial_link_settings


def _start_emulator(cfg_path: Path, *extra: str, duration_s: float = 60.0):
    """Start the serial emulator of this project's NSP dialect (``--wheel rwdither-nsp``; the serial
    default is rw4-12, tests/test_wheel_rw4_12.py); return (process, its start-up lines) once it says
    it is emulating."""
    return start_emulator(cfg_path, "--wheel", "rwdither-nsp", *extra, duration_s=duration_s)


def _stop_emulator(proc) -> tuple[int, str, dict]:
    """SIGTERM; return (exit code, remaining output, the wheel counters it printed at exit)."""
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=15)
    counters = {}
    for line in out.splitlines():
        if line.startswith("wheel: "):
            counters = ast.literal_eval(line[len("wheel: "):])
    return proc.returncode, out, counters


def _bench(cfg_path: Path, tmp_path: Path, *extra: str):
    """``rwdither bench CFG --experiment reversal --json`` as a process; (rc, metrics, stderr, the
    per-phase telemetry logs it wrote under its --out directory)."""
    out_dir = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg_path), "--experiment", "reversal",
                        "--json", "--out", str(out_dir), *extra],
                       capture_output=True, text=True, cwd=REPO, timeout=120)
    metrics = json.loads(r.stdout) if r.returncode in (0, 4) else None     # 4: ended in a fault, metrics printed
    return r.returncode, metrics, r.stderr, sorted(out_dir.rglob("*.log.csv"))


def test_bench_reversal_against_emulator_process(tmp_path):
    """Two processes in real time, as with hardware: each case's ramp takes the wheel through zero,
    no fault, and every request the wheel received was answered."""
    cfg_path = tmp_path / "bench.yaml"
    proc, lines = _start_emulator(cfg_path)
    try:
        assert any(line.startswith("serial wheel (rwdither-nsp, 115200 baud): /dev/") for line in lines), lines
        assert "faults: none\n" in lines
        doc = yaml.safe_load(cfg_path.read_text())
        assert doc["bench"]["wheel_bus"] == "serial" and doc["serial_wheel"]["baudrate"] == 115200
        rc, m, err, _ = _bench(cfg_path, tmp_path, "--duration", "2")
    finally:
        erc, out, counters = _stop_emulator(proc)
    assert rc == 0, err
    assert m["experiment"] == "reversal" and "stuck_s" in m
    assert m["cycles"] > 0 and m["faults"] == 0, m
    assert m["cycles"] == sum(c["cycles"] for c in m["cases"].values())
    for name, c in m["cases"].items():
        assert c["faults"] == 0 and "stuck_s" in c
        assert c["max_rate_rad_s"] > 0.0 > c["min_rate_rad_s"], (name, c)     # a reversal through zero
    assert erc == 0, out
    assert counters["requests"] > 0 and counters["replies"] == counters["requests"], counters
    assert counters["dropped"] == counters["stuck"] == 0


def test_stuck_telemetry_fault_ends_in_safe_mode(tmp_path):
    """``--fault stuck`` at a non-default baud rate: the link boots (PING/INIT need no telemetry), the
    backend sees stale telemetry, the flight code goes SAFE with zero torque, the bench run ends
    with the fault exit code (4) after reporting the faulted cycles. The backend's fault latches, so the
    session ends with the phase it happened in, the calibration's tare (no further phase runs against
    the faulted wheel), and that phase stops within a few cycles of SAFE."""
    cfg_path = tmp_path / "bench.yaml"
    proc, lines = _start_emulator(cfg_path, "--fault", "stuck", "--baudrate", "38400")
    try:
        assert "faults: stuck\n" in lines, lines
        assert any("38400 baud" in line for line in lines), lines
        rc, m, err, logs = _bench(cfg_path, tmp_path, "--duration", "1")
    finally:
        erc, out, counters = _stop_emulator(proc)
    assert rc == 4 and "ended in a fault" in err and "'calibration tare'" in err, err
    # the telemetry is stuck from the start: the session ends with the first phase, the torque
    # sensor's tare, and no experiment phase starts against the faulted wheel
    first = [read_log(p) for p in logs if read_log(p).meta.get("phase", "") == "calibration tare"]
    assert len(first) == 1 and len(logs) == 1
    assert m["measured"] is False and m["calibration"]["backend_fault"] == m["backend_fault"], m
    # the phase ends within a few control cycles of SAFE
    assert all(d.n_records < 25 for d in first), [d.n_records for d in first]
    assert m["cycles"] > 0
    assert 0 < m["faults"] <= m["cycles"], m
    assert logs, "no telemetry logs written"
    faulted, safe_phases = 0, 0
    for path in logs:
        d = read_log(path)
        seen = False
        for mode, fault, torque, enable in zip(d["mode"], d["drive_fault_0"], d["cmd_torque_nm_0"], d["enable_0"], strict=False):
            seen = seen or bool(fault)
            faulted += int(bool(fault))
            if seen:                       # SAFE latches in the flight code: zero torque, disabled
                assert mode == int(Mode.SAFE) and torque == 0.0 and enable == 0, path
        safe_phases += all(int(x) == int(Mode.SAFE) for x in d["mode"])
    assert faulted >= m["faults"]
    assert erc == 0, out
    assert counters["stuck"] > 0 and counters["dropped"] == 0, counters


def test_silent_wheel_at_start_up_is_one_message_not_a_traceback(tmp_path):
    """A wheel that never answers (every request dropped from t = 0): the bench's start-up fails,
    and `rwdither bench` says so in one line, zeroes and disables, and exits 3 (no traceback)."""
    cfg_path = tmp_path / "bench.yaml"
    proc, lines = _start_emulator(cfg_path, "--fault", "drop")
    try:
        rc, m, err, _ = _bench(cfg_path, tmp_path, "--duration", "1")
    finally:
        _stop_emulator(proc)
    assert rc == 3 and m is None
    assert "rwdither bench: device error:" in err and "Traceback" not in err, err


def test_baudrate_reaches_written_config(tmp_path):
    cfg_path = tmp_path / "bench.yaml"
    r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--wheel", "rwdither-nsp", "--baudrate", "57600",
                        "--duration", "0.2", "--write-config", str(cfg_path)],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "57600 baud" in r.stdout
    sec = yaml.safe_load(cfg_path.read_text())["serial_wheel"]
    assert sec["baudrate"] == 57600
    p = SerialWheelParams.from_mapping(sec)          # the backend accepts it as written
    assert p.baudrate == 57600 and 2 * p.reply_timeout_s < 1.0 / p.poll_hz


@pytest.mark.parametrize("baud", [4_000_000, 115200, 57600, 38400, 19200, 14400])
def test_link_settings_fit_the_wire(baud):
    """The written poll settings leave room for the longest exchange's wire time at every rate."""
    t = NspTable.load()
    host, wheel = t.addresses.host, t.addresses.wheel
    tlm = t.commands["read_telemetry"]
    exchange = (len(encode_packet(wheel, host, tlm, True, False, b""))
                + len(encode_packet(host, wheel, tlm, False, True, bytes(t.telemetry_bytes))))
    wire_s = exchange * 10 / baud
    sec = bench_config("serial", "/dev/pts/7", None, {}, torque_limit_nm=0.5, baudrate=baud,
                       profile="rwdither-nsp")["serial_wheel"]
    assert sec["baudrate"] == baud
    p = SerialWheelParams.from_mapping(sec)
    assert p.reply_timeout_s > wire_s and 2 * p.reply_timeout_s < 1.0 / p.poll_hz
    if baud >= 115200:                               # the backend's defaults (50 Hz, 8 ms) fit
        assert "poll_hz" not in sec and "reply_timeout_s" not in sec and not serial_link_settings(baud)


def test_fault_tokens_map_onto_faultspec():
    assert parse_fault("stuck") == FaultSpec(FaultKind.STUCK)
    assert parse_fault("delay:0.02") == FaultSpec(FaultKind.DELAY, delay_s=0.02)
    assert parse_fault("nack:start_s=5:count=3") == FaultSpec(FaultKind.NACK, start_s=5.0, count=3)
    spec = parse_fault("drop:start_s=1.5:end_s=4:commands=read_telemetry,write_mode")
    assert spec == FaultSpec(FaultKind.DROP, start_s=1.5, end_s=4.0, commands=("read_telemetry", "write_mode"))
    assert math.isinf(parse_fault("corrupt_crc").end_s)
    for s in (spec, parse_fault("delay:delay_s=0.03:count=2"), parse_fault("stuck:start_s=10")):
        assert parse_fault(describe_fault(s)) == s


@pytest.mark.parametrize("argv, token", [
    (["--baudrate", "0"], "'0'"),
    (["--baudrate", "-9600"], "'-9600'"),
    (["--baudrate", "fast"], "'fast'"),
    (["--baudrate", "99999999"], "'99999999'"),
    (["--baudrate", "9600"], "'9600'"),                     # valid UART rate, too slow for the poll
    (["--fault", "drop:0.1"], "'0.1'"),
    (["--fault", "explode"], "'explode'"),
    (["--fault", "delay"], "'delay'"),
    (["--fault", "delay:-1"], "'delay:-1'"),
    (["--fault", "nack:count=zero"], "'count=zero'"),
    (["--fault", "stuck:bogus=1"], "'bogus'"),
    (["--fault", "drop:commands=spin"], "'spin'"),
    (["--fault", "drop:start_s=3:end_s=2"], "'drop:start_s=3:end_s=2'"),
])
def test_bad_option_is_one_message_and_exit_2(argv, token, capsys):
    with pytest.raises(SystemExit) as e:
        main(["emulate", "--wheel-bus", "serial", "--duration", "0.1", *argv])
    assert e.value.code == 2
    cap = capsys.readouterr()
    assert "emulating" not in cap.out
    err = [line for line in cap.err.splitlines() if "error" in line]
    assert len(err) == 1 and argv[0] in err[0] and token in err[0], cap.err
    assert "Traceback" not in cap.err


def test_bad_fault_as_a_process_and_serial_options_on_can(capsys):
    r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--wheel-bus", "serial",
                        "--fault", "corrupt_crc:0.05", "--duration", "0.1"],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "'0.05'" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert main(["emulate", "--fault", "stuck", "--duration", "0.1"]) == 2
    assert main(["emulate", "--baudrate", "57600", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "--fault applies to --wheel-bus serial only" in err and "--baudrate applies" in err
