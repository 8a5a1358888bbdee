"""Stop signals to real processes: ``rwdither bench`` in real time against the ``rwdither emulate``
process (CiA 402 drive behind an SLCAN adapter on a pty), and ``rwdither sim``.

SIGINT, SIGTERM and SIGHUP each end the bench the same way: zero torque then disable are the last
torque frames on the wire (the raw CAN log the bench writes is the wire record), every log is whole,
one line on stderr, and the exit code is 128 + the signal's number (130, 143, 129; fsw.errors.ExitCode).
"""
from __future__ import annotations

import os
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
from rwdither.ground.logs import read_log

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


# --- the other long-running commands: montecarlo, design, replay, sim's figures --------------------

def _stop_when(argv: list[str], sig: signal.Signals, ready, timeout_s: float = 120.0):
    """Start ``rwdither ARGV`` in its own session; once ``ready(proc, stderr_so_far)`` holds, send
    ``sig``. -> (proc, stdout, stderr, the pids of its descendants when the signal went)."""
    import threading

    import psutil
    proc = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, start_new_session=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    end = time.monotonic() + timeout_s
    try:
        while not ready(proc, "".join(err)):
            if proc.poll() is not None:
                reader.join(5)
                pytest.fail(f"ended before the signal ({proc.returncode}):\n{proc.stdout.read()}\n{''.join(err)}")
            if time.monotonic() > end:
                pytest.fail(f"not ready within {timeout_s} s:\n{''.join(err)}")
            time.sleep(0.01)
        kids = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
        proc.send_signal(sig)
        out = proc.stdout.read()
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(10)
    return proc, out, "".join(err), kids


def _none_alive(pids: list[int], timeout_s: float = 10.0) -> list[int]:
    """The pids still running (a zombie, already reparented and about to be reaped, is not running)."""
    import psutil

    def alive(pid: int) -> bool:
        try:
            return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False
    end = time.monotonic() + timeout_s
    while (left := [p for p in pids if alive(p)]) and time.monotonic() < end:
        time.sleep(0.1)
    return left


def _stop_lines(stderr: str, command: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith(f"rwdither {command}: stopped (")]


def test_montecarlo_sigterm_keeps_the_runs_done(tmp_path):
    from rwdither.harness.montecarlo import read_table
    out = tmp_path / "out"
    n = 200
    proc, stdout, stderr, kids = _stop_when(
        ["montecarlo", "--n", str(n), "--batch", "4", "--workers", "1", "--case", "offset",
         "--set", "scenario.duration_s=300", "--no-plots", "--out", str(out)], signal.SIGTERM,
        lambda p, err: " runs, " in err)                      # the first progress line: runs are done
    assert proc.returncode == ExitCode.TERMINATED, stderr
    assert "Traceback" not in stderr and "leaked" not in stderr, stderr
    (line,) = _stop_lines(stderr, "montecarlo")
    assert "(SIGTERM)" in line and f"of {n} runs finished" in line, stderr
    rows = read_table(out / "montecarlo.csv")          # the finished runs, whole rows
    assert 0 < len(rows) < n and all(r["case"] == "offset" for r in rows)
    assert f"stopped after {len(rows)} of {n} runs" in stdout and "offset" in stdout, stdout
    assert kids and not _none_alive(kids), "processes of the cluster left running"


def test_design_sigterm_writes_the_best_so_far(tmp_path):
    from rwdither.fsw import config as cfgmod
    target = tmp_path / "best.yaml"
    proc, stdout, stderr, kids = _stop_when(
        ["design", "--n", "4", "--trials", "40", "--generation", "1", "--workers", "1",
         "--set", "scenario.duration_s=200", "--write-config", str(target)], signal.SIGTERM,
        lambda p, err: "design: 1/40 designs" in err)
    assert proc.returncode == ExitCode.TERMINATED, stderr
    assert "Traceback" not in stderr and "leaked" not in stderr, stderr
    (line,) = _stop_lines(stderr, "design")
    assert "(SIGTERM)" in line and str(target) in line, stderr
    assert "stopped after" in stdout and "best" in stdout, stdout
    text = target.read_text()
    assert "# stopped (SIGTERM) after" in text
    assert cfgmod.load(target).compensation.offset and target.with_name("best.bench.yaml").is_file()
    assert kids and not _none_alive(kids), "processes of the cluster left running"


def test_replay_sigterm_one_line_and_a_partial_statement(tmp_path):
    out = tmp_path / "out"
    log = tmp_path / "run.log.csv"
    p = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "sim", "--case", "offset", "--set",
                        "scenario.duration_s=30", "--no-plots", "--out", str(out), "--log", str(log)],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    assert p.returncode == 0, p.stderr
    # --realtime paces the 150 cycles at the logged times: 30 s, time enough for the signal
    proc, stdout, stderr, _ = _stop_when(["replay", str(log), "--diff", "--realtime", "--out", str(out)],
                                         signal.SIGTERM, lambda p, err: time.sleep(3.0) is None)
    assert proc.returncode == ExitCode.TERMINATED, stderr
    assert "Traceback" not in stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "stopped (SIGTERM)" in lines[0] and "did not finish" in lines[0], stderr
    assert not list(out.glob("*.tmp")) and not list(out.glob("*.replay.log.csv"))


def test_replay_piece_process_killed_when_the_wait_is_interrupted(tmp_path):
    """Ctrl-C (or a stop signal) while waiting for a piece's process: it is killed and reaped, not
    waited for to the end of its piece."""
    from rwdither.ground.replay import _collect
    done = tmp_path / "finished"
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                         # a piece that would take 10 s
        os.close(r)
        time.sleep(10.0)
        done.write_text("x")
        os._exit(0)
    os.close(w)

    def interrupt(_s, _f):
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.3)
        with pytest.raises(KeyboardInterrupt):
            _collect(pid, r, time.monotonic() + 60.0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)      # reaped already
    assert not done.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_sim_stopped_while_drawing_reaps_the_figure_child(tmp_path, sig):
    import psutil

    def drawing(proc, _err) -> bool:     # plots.render has forked its child
        try:
            return bool(psutil.Process(proc.pid).children())
        except psutil.NoSuchProcess:
            return False
    proc, _, stderr, kids = _stop_when(["sim", "--case", "offset", "--set", "scenario.duration_s=300",
                                        "--no-logs", "--out", str(tmp_path / "out")], sig, drawing)
    assert proc.returncode == CODES[sig], stderr
    assert "Traceback" not in stderr and "Error" not in stderr, stderr
    (line,) = _stop_lines(stderr, "sim")
    assert f"({sig.name}) while drawing the figures" in line, stderr
    assert kids and not _none_alive(kids, timeout_s=2.0), "the figure child left running"


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_stop_whose_raise_was_swallowed_is_raised_at_the_next_check():
    """A SIGTERM that lands inside code that ignores exceptions (here a ``__del__``; in CI it was the
    Dask garbage-collector callback) loses the handler's ``KeyboardInterrupt``: ``check()`` raises it
    again, so the command still stops at its next progress step."""
    from rwdither.tools.signals import stop_signals

    class Finalized:
        def __del__(self):
            signal.raise_signal(signal.SIGTERM)   # the handler runs here; its raise is "ignored"
            for _ in range(10):                   # the eval loop's next check runs the handler here
                pass

    with stop_signals() as stop:
        stop.check()                              # no signal yet: nothing raised
        obj = Finalized()
        del obj                                   # prints "Exception ignored in ... __del__"
        assert stop.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            stop.check()
    assert stop.exit_code() == ExitCode.TERMINATED
