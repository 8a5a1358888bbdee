"""Real-time soak of the bench against both emulators (a benchmark, not a test).

For each emulator (``--bus can``: the CiA 402 drive behind the SLCAN adapter on a pty; ``--bus serial``:
the NSP wheel on a pty), ``rwdither emulate`` runs as its own process, exactly as for a bench
without hardware, and this process flies the bench's real-time loop (``harness.bench.RealRig`` +
``BenchPhase``, threaded drivers, ``MonotonicClock``) against it for ``--duration`` seconds under a
slow sinusoidal torque request that reverses the wheel through zero rate again and again, with the
telemetry, high-rate and event logs streaming to a scratch directory (removed afterwards). The run is
split into phases of ``--phase`` seconds, each its own ``BenchPhase`` (as an experiment's phases are),
so what a phase keeps in memory for its metrics is released when it ends; what grows is what leaks.

Reported per emulator: control cycles, drive ticks, tick slips and control deadline slips, the
worst lag, the faulted cycles, each backend fault (when, which, the phase's worst lag and the host's
load average then; after a fault the bench is brought up again and the soak goes on), the driver's
counters of note, the highest 1-minute load average seen, and the resident set size (VmRSS) at the
start, the end and its maximum, sampled once per phase. ``--bus both`` runs the two emulators at
the same time (two processes), so a 2 h soak of both takes 2 h.

    python benchmarks/soak.py --duration 7200            # the 2 h soak, both emulators in turn
    python benchmarks/soak.py --duration 300 --bus serial --json
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


EMULATOR_ARGS: list[str] = []      # --emulator-arg: passed on to `rwdither emulate` (e.g. a --fault)


def start_emulator(bus: str, cfg_path: Path, duration_s: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--wheel-bus", bus,
                             "--duration", str(duration_s), "--write-config", str(cfg_path), *EMULATOR_ARGS],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    end = time.monotonic() + 60
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("emulating"):
            return proc
    proc.kill()
    raise SystemExit(f"emulator ({bus}) did not start")


def _counters(rig) -> dict:
    return {k: v for k, v in getattr(rig.backend, "counters", {}).items()
            if v and k in ("overruns", "io_errors", "timeouts", "crc_errors", "send_errors", "malformed",
                           "tpdo_missed", "faults", "internal_errors", "unexpected", "reenabled_unseen")}


def soak(bus: str, duration_s: float, phase_s: float) -> dict:
    """One emulator for ``duration_s``. A backend fault is recorded (when, which, the phase's worst lag
    and the host's load average then) and the bench is brought up again, as an operator would, so one
    fault does not end the soak: the report is the rate of faults over the whole run."""
    from rwdither.drivers.base import DriverError
    from rwdither.harness import bench
    scratch = Path(tempfile.mkdtemp(prefix=f"rwdither-soak-{bus}-"))
    cfg_path = scratch / "bench.yaml"
    emu = start_emulator(bus, cfg_path, duration_s + 120.0)
    try:
        b = bench.load_bench(str(cfg_path))
        flight = b["flight"]
        rss0 = rss_kib()
        rss_max = rss0
        t_wall0 = time.monotonic()
        b2 = flight.wheel.beta2_nm
        totals = {"cycles": 0, "ticks": 0, "tick_slips": 0, "deadline_slips": 0, "faulted_cycles": 0,
                  "max_lag_s": 0.0, "phases": 0, "restarts": 0, "max_load_1min": 0.0}
        faults: list[dict] = []
        counters: dict[str, int] = {}
        cfg = bench._phase_config(flight, "offset_dither")
        with bench.throttled_warnings():
            while time.monotonic() - t_wall0 < duration_s:
                rig = bench.RealRig(b, scratch)
                rig.log_files_for = bench.default_log_paths(scratch, "soak")
                try:
                    try:
                        rig.start()
                    except DriverError as e:
                        # the device did not come back (a host stall in its boot): a fault of its own,
                        # and another try after a pause, as an operator would
                        faults.append({"t_s": round(time.monotonic() - t_wall0, 1), "fault": f"boot: {e}",
                                       "phase_max_lag_s": 0.0, "load_1min": os.getloadavg()[0]})
                        print(f"soak {bus}: the bench did not come up ({e}); trying again", file=sys.stderr)
                        time.sleep(5.0)
                        continue
                    while time.monotonic() - t_wall0 < duration_s:
                        left = duration_s - (time.monotonic() - t_wall0)
                        loop = bench.BenchPhase(rig, cfg, end_on_fault=True, phase=f"soak {totals['phases']}")
                        t0 = loop.t0
                        # +-1.5 beta2 over a 40 s period: the wheel reverses through zero rate every 20 s
                        loop.run(min(phase_s, left), lambda t, w: 1.5 * b2 * math.sin(2 * math.pi * (t - t0) / 40.0))  # noqa: B023 (called within the iteration)
                        loop.zero()
                        loop.close_logs()
                        totals["cycles"] += len(loop.records)
                        totals["ticks"] += len(loop.hr)
                        totals["tick_slips"] += loop.slips
                        totals["deadline_slips"] += loop.control_slips
                        totals["faulted_cycles"] += loop.faults
                        totals["max_lag_s"] = max(totals["max_lag_s"], loop.max_lag_s)
                        totals["phases"] += 1
                        load1 = os.getloadavg()[0]
                        totals["max_load_1min"] = max(totals["max_load_1min"], load1)
                        for p in loop.log_paths + ([loop.event_log_path] if loop.event_log_path else []):
                            Path(p).unlink(missing_ok=True)        # the disk is not what is soaked
                        rig.loops.clear()
                        rss_max = max(rss_max, rss_kib())
                        fault = rig.backend_fault
                        if fault is not None:
                            faults.append({"t_s": round(time.monotonic() - t_wall0, 1), "fault": fault,
                                           "phase_max_lag_s": round(loop.max_lag_s, 4), "load_1min": load1})
                            print(f"soak {bus}: fault {fault} at {faults[-1]['t_s']} s (phase max lag "
                                  f"{loop.max_lag_s * 1e3:.0f} ms, load {load1:.1f}); bringing the bench up again",
                                  file=sys.stderr)
                            break
                finally:
                    for k, v in _counters(rig).items():
                        counters[k] = counters.get(k, 0) + v
                    rig.close()
                if faults and time.monotonic() - t_wall0 < duration_s:
                    totals["restarts"] += 1
                    time.sleep(2.0)          # the emulated drive's heartbeat consumer and NMT settle
        return {"bus": bus, "duration_s": round(time.monotonic() - t_wall0, 1), **totals,
                "faults": faults, "driver_counters": counters,
                "rss_start_kib": rss0, "rss_end_kib": rss_kib(), "rss_max_kib": rss_max}
    finally:
        emu.send_signal(signal.SIGTERM)
        try:
            emu.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            emu.kill()
        shutil.rmtree(scratch, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=7200.0, help="seconds per emulator (default 2 h)")
    ap.add_argument("--phase", type=float, default=60.0, help="seconds per phase (one BenchPhase each)")
    ap.add_argument("--bus", choices=("can", "serial", "both"), default="both")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--emulator-arg", action="append", default=[], metavar="ARG",
                    help="an argument for `rwdither emulate` (repeatable), e.g. --emulator-arg=--fault "
                         "--emulator-arg=drop:start_s=20:end_s=22 to see a fault and the bench brought up again")
    a = ap.parse_args()
    EMULATOR_ARGS.extend(a.emulator_arg)
    buses = ("can", "serial") if a.bus == "both" else (a.bus,)
    if len(buses) == 1:
        results = [soak(buses[0], a.duration, a.phase)]
    else:
        # one process per emulator, side by side: each soaks its own bench for the whole duration
        from concurrent.futures import ProcessPoolExecutor, as_completed
        results = []
        with ProcessPoolExecutor(max_workers=len(buses)) as ex:
            futs = {ex.submit(soak, bus, a.duration, a.phase): bus for bus in buses}
            for f in as_completed(futs):
                try:
                    r = f.result()
                except Exception as e:  # noqa: BLE001 - one emulator's crash must not lose the other's report
                    r = {"bus": futs[f], "error": f"{type(e).__name__}: {e}"}
                print(json.dumps(r), file=sys.stderr, flush=True)      # each as soon as it is known
                results.append(r)
    if a.json:
        print(json.dumps(results, indent=2))
    else:
        for r in results:
            if "error" in r:
                print(f"{r['bus']:>6}: the soak itself failed: {r['error']}")
                continue
            print(f"{r['bus']:>6}: {r['duration_s']:.0f} s, {r['cycles']} control cycles, {r['ticks']} ticks, "
                  f"{r['tick_slips']} tick slips, {r['deadline_slips']} deadline slips, max lag "
                  f"{r['max_lag_s'] * 1e3:.1f} ms, {r['faulted_cycles']} faulted cycles, "
                  f"{len(r['faults'])} faults {[f['fault'] for f in r['faults']] or ''}, {r['restarts']} restarts, "
                  f"max load {r['max_load_1min']:.1f}, RSS {r['rss_start_kib']} -> {r['rss_end_kib']} KiB "
                  f"(max {r['rss_max_kib']}), counters {r['driver_counters'] or '-'}")
    return 0 if all("error" not in r and not r["faults"] and r["faulted_cycles"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
