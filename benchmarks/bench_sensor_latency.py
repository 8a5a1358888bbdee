"""Torque sensor latency, sample to flight code, for each sensor kind at its default rate (pty, real time).

Each kind's emulator (``harness.sensors``: native frames, Modbus RTU through pymodbus's server,
ASCII lines) runs on its own threads at 100 Hz and its driver is the threaded one ``RealRig``
builds. The source hands out a counter (sample ``k`` reads ``k`` uN-m) and records when the device
took sample ``k`` (``time.monotonic``), so every reading the driver serves names the instant it
was sampled. Reported per kind:

* ``transport``: sample taken -> reading available in the driver (its arrival stamp), the first
  arrival of each sample: median, p99, max (ms). Native and ASCII stream every sample; Modbus
  polls at 100 Hz, so its latency includes the wait from the register update to the next poll.
* ``age at read``: the age of the newest reading at the instants the flight code reads it, read at
  random instants (what the 2-5 Hz flight loop sees, which does not run in phase with the sensor):
  median, p99 (ms).
* the driver's error counters over the run (all 0 on a healthy line).

    python benchmarks/bench_sensor_latency.py                  # 20 s per kind
    python benchmarks/bench_sensor_latency.py --seconds 5 --kinds modbus --json
"""
from __future__ import annotations

import argparse
import json
import random
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from rwdither.harness import sensors  # noqa: E402


class WallClock:
    """``time.monotonic`` itself, the time base the source records the samples in."""

    def now_s(self) -> float:
        return time.monotonic()


class CountingSource:
    def __init__(self) -> None:
        self.k = 0
        self.t: dict[int, float] = {}
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            self.k += 1
            self.t[self.k] = time.monotonic()
            return self.k * 1e-6


def pct(x, q) -> float:
    return float(np.percentile(np.asarray(x), q)) * 1e3 if len(x) else float("nan")


def run(kind: str, seconds: float, rate_hz: float = 100.0, seed: int = 3) -> dict:
    src = CountingSource()
    emu = sensors.emulate(kind, sensors.EmulatorContext(source=src, rate_hz=rate_hz, lockstep=False))
    drv = sensors.build(emu.section, WallClock(), threaded=True)
    emu.device.start()
    drv.start()
    rng = random.Random(seed)
    first_seen: dict[int, float] = {}
    ages: list[float] = []
    stop = threading.Event()

    def watch() -> None:
        # each reading's arrival stamp, read off the driver's newest reading every 1 ms (a sample
        # period is 10 ms, so none is missed unless the host stalls)
        while not stop.is_set():
            s = drv.last_sample
            if s is not None:
                first_seen.setdefault(int(round(s.torque_nm * 1e6)), s.t_s)
            stop.wait(0.001)

    w = threading.Thread(target=watch, daemon=True)
    try:
        time.sleep(0.5)                                   # past the open and the first (probation) line
        w.start()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            time.sleep(rng.uniform(0.005, 0.05))          # the flight code reads at arbitrary instants
            drv.read_torque()
            s = drv.last_sample
            if s is None:
                continue
            k = int(round(s.torque_nm * 1e6))
            if k in src.t:
                ages.append(time.monotonic() - src.t[k])
    finally:
        stop.set()
        w.join(1.0)
        drv.stop()
        emu.device.close()
    transport = [t - src.t[k] for k, t in first_seen.items() if k in src.t]
    errors = {k: v for k, v in drv.counters.items()
              if v and k not in ("frames", "requests", "overwritten", "garbage_bytes")}
    return {"kind": kind, "rate_hz": rate_hz, "seconds": seconds, "samples": src.k,
            "readings": drv.counters["frames"],
            "transport_ms": {"median": pct(transport, 50), "p99": pct(transport, 99), "max": pct(transport, 100),
                             "n": len(transport)},
            "age_at_read_ms": {"median": pct(ages, 50), "p99": pct(ages, 99), "n": len(ages)},
            "errors": errors}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--kinds", nargs="+", default=[k for k in ("native", "modbus", "ascii") if k in sensors.KINDS])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = [run(kind, a.seconds) for kind in a.kinds]
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{'kind':8} {'samples':>8} {'readings':>8}  transport ms (median / p99 / max)   age at read ms "
              f"(median / p99)  errors")
        for r in out:
            t, g = r["transport_ms"], r["age_at_read_ms"]
            print(f"{r['kind']:8} {r['samples']:8d} {r['readings']:8d}  {t['median']:8.2f} / {t['p99']:6.2f} / "
                  f"{t['max']:6.2f}          {g['median']:8.2f} / {g['p99']:6.2f}       {r['errors'] or '-'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
