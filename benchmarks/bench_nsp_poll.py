"""NSP serial wheel poll benchmark: round-trip latency and missed polls at 50 Hz over a pty.

Runs ``drivers.nsp_wheel.NspWheel`` (threaded, MonotonicClock) against the threaded
``sim.nsp_wheel_device.NspWheelDevice`` on a pseudo-terminal at 115200 baud, with a held torque
command and electronics dither, and reports per-exchange round trip (write_mode, read_telemetry:
median, p99, max), poll cycles run, periods skipped on overrun (missed polls), timeouts, the
worst cycle start lag, and supervision faults (each recorded and cleared so the run goes on). The device holds each reply for the wire time of request + reply, so the
round trip floor is the bus time (1.65 ms write_mode, 2.08 ms read_telemetry at 115200 8N1).

    python benchmarks/bench_nsp_poll.py                 # 600 s
    python benchmarks/bench_nsp_poll.py --seconds 30 --json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from rwdither.drivers.nsp import NspTable  # noqa: E402
from rwdither.drivers.nsp_wheel import NspWheel, SerialWheelParams, bus_budget  # noqa: E402
from rwdither.fsw import config  # noqa: E402
from rwdither.fsw.clock import MonotonicClock  # noqa: E402
from rwdither.fsw.interfaces import WheelCommand  # noqa: E402
from rwdither.sim.nsp_wheel_device import NspWheelDevice  # noqa: E402


def run(seconds: float, poll_hz: float, baudrate: int) -> dict:
    cfg = config.load()
    table = NspTable.load()
    dev, path = NspWheelDevice.open_pty(cfg.wheel, baudrate=baudrate, rate_rad_s=2.0,
                                        command_timeout_s=1.0)
    dev.start()
    params = SerialWheelParams.from_mapping({"port": path, "baudrate": baudrate, "poll_hz": poll_hz,
                                             "torque_limit_nm": 0.2})
    w = NspWheel(params, table, cfg.tach_format(), MonotonicClock(), threaded=True)
    w.rtt_log = []
    try:
        w.start()
        t_boot = len(w.rtt_log)
        w.write_command(WheelCommand(0.0, 0.0, 1, dither_enabled=True, dither_amplitude_nm=0.014,
                                     dither_freq_rad_s=22.0))
        t_end = time.monotonic() + seconds
        faults: list[tuple[float, str, str | None]] = []
        while time.monotonic() < t_end:
            time.sleep(min(0.05, max(0.0, t_end - time.monotonic())))
            if w.fault is not None:
                # record and release, so one scheduling stall does not end the measurement
                faults.append((round(w.clock.now_s(), 3), w.fault, w.fault_detail))
                w.clear_fault()
    finally:
        w.stop()
        dev.stop()
    log = w.rtt_log[t_boot:]
    out: dict = {"seconds": seconds, "poll_hz": poll_hz, "baudrate": baudrate,
                 "polls": w.counters["polls"], "expected_polls": int(seconds * poll_hz),
                 "missed_polls": w.counters["poll_slips"], "timeouts": w.counters["timeouts"],
                 "late_replies": w.counters["late_replies"], "crc_errors": w.counters["crc_errors"],
                 "io_errors": w.counters["io_errors"], "faults": faults,
                 "max_cycle_lag_ms": 1e3 * w.max_lag_s,
                 "bus_budget": bus_budget(table, baudrate)}
    for name in ("write_mode", "read_telemetry"):
        r = np.array([x[2] for x in log if x[1] == name and x[3] == "ok"]) * 1e3
        out[name] = {"n": int(r.size), "median_ms": float(np.median(r)) if r.size else None,
                     "p99_ms": float(np.percentile(r, 99)) if r.size else None,
                     "max_ms": float(r.max()) if r.size else None}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--poll-hz", type=float, default=50.0)
    ap.add_argument("--baudrate", type=int, default=115200)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    res = run(a.seconds, a.poll_hz, a.baudrate)
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"NSP poll over a pty: {a.seconds:g} s at {a.poll_hz:g} Hz, {a.baudrate} baud")
    print(f"{'exchange':<16}{'n':>8}{'median ms':>11}{'p99 ms':>9}{'max ms':>9}")
    for name in ("write_mode", "read_telemetry"):
        r = res[name]
        fmt = lambda v: f"{v:9.3f}" if v is not None else f"{'-':>9}"  # noqa: E731
        print(f"{name:<16}{r['n']:>8}  {fmt(r['median_ms'])}{fmt(r['p99_ms'])}{fmt(r['max_ms'])}")
    print(f"polls {res['polls']} of {res['expected_polls']}, missed (skipped periods) {res['missed_polls']}, "
          f"timeouts {res['timeouts']}, late replies {res['late_replies']}, "
          f"io errors {res['io_errors']}, max cycle lag {res['max_cycle_lag_ms']:.2f} ms")
    print(f"faults (recorded, then cleared): {len(res['faults'])} {res['faults'][:5]}")
    b = res["bus_budget"]
    print(f"bus budget: {b['total_bytes']} bytes/poll, {1e3 * b['poll_time_s']:.2f} ms, "
          f"max {b['max_poll_hz']:.0f} Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
