"""Sample-to-flight-code latency of the CiA 404 torque sensor at its default rate (one TPDO per SYNC).

Threaded, in real time, on a python-can ``virtual`` bus: ``CanopenWheel`` (100 Hz SYNC,
``MonotonicClock``) with ``SimCia402Drive`` and the ``SimCia404Sensor`` node beside it (wall-clock
heartbeat), the ``Cia404TorqueSensor`` driver on the wheel's network, and the bench's own
``BenchPhase`` on top (case offset_dither, a slow torque request through zero rate), which reads the
sensor every drive tick (the high-rate samples the HIL coupling averages) and hands the control
tick's reading to the flight code. A sniffer bus records the wire. The sample instant is the SYNC
the node sampled at (the TPDO answers the latest SYNC before it). Reports (median, p99, max):

* SYNC -> sensor TPDO on the wire (the node's answer);
* SYNC -> sample in the driver (its arrival stamp);
* SYNC -> read by the bench loop (every drive tick), and -> the flight code (control ticks only):
  the age of the reading when the loop takes it; the loop ticks on its own phase of the 100 Hz
  grid, so this includes the wait for the next tick (up to one period);

and the samples lost (SYNCs without a sensor TPDO), the driver's counters and faults.

    python benchmarks/bench_cia404_latency.py --seconds 60 [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import uuid

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import can  # noqa: E402
import canopen  # noqa: E402
from bench_can_cycle import _Sniffer, _stats  # noqa: E402  (this folder: SYNC/TPDO sniffer, latency stats)
from rwdither.drivers.canopen_wheel import (
    CanopenWheel,  # noqa: E402
    can_params,  # noqa: E402
)
from rwdither.fsw import config  # noqa: E402
from rwdither.fsw.clock import MonotonicClock  # noqa: E402
from rwdither.harness.bench import BenchPhase, Rig, _phase_config  # noqa: E402
from rwdither.harness.cia404 import EMULATED_NODE_ID, build_cia404, emulated_section, start_emulated_node  # noqa: E402
from rwdither.sim.cia402_drive import SimCia402Drive  # noqa: E402


class _Rig(Rig):
    def __init__(self, wheel, sensor, clock, drive_hz: float) -> None:
        self.backend, self.sensor, self.clock = wheel, sensor, clock
        self.drive_hz, self.lockstep = drive_hz, False
        self.loops = None


def run(seconds: float, cycle_hz: float = 100.0) -> dict:
    canopen.Network.NOTIFIER_CYCLE = 0.05
    cfg = config.load()
    ch = f"bench404-{uuid.uuid4().hex[:8]}"
    mk = lambda: can.Bus(interface="virtual", channel=ch, receive_own_messages=False)  # noqa: E731
    drive_bus, sniff_bus = mk(), mk()
    drive = SimCia402Drive(drive_bus, 5, cfg.wheel, cycle_hz=cycle_hz, heartbeat_clock="wall")
    drive.start()
    node = start_emulated_node(drive.network, lambda: drive.wheel.reaction_torque_nm, cycle_hz=cycle_hz,
                               heartbeat_clock="wall")
    sniffer = _Sniffer(EMULATED_NODE_ID)
    notifier = can.Notifier(sniff_bus, [sniffer], timeout=0.05)
    params = can_params({"channel": ch, "node_id": 5, "cycle_hz": cycle_hz,
                         "rated_torque_nm": cfg.wheel.motor_torque_limit_nm,
                         "torque_limit_nm": cfg.wheel.motor_torque_limit_nm})
    clock = MonotonicClock()
    origin = time.monotonic() - clock.now_s()
    wall_minus_mono = time.time() - time.monotonic()
    wheel = CanopenWheel(params, cfg.tach_format(), clock, threaded=True)
    sensor = build_cia404(emulated_section(), wheel, clock, threaded=True)
    reads: list[tuple[float, float]] = []          # (read at, monotonic; sample arrival, monotonic)
    read = sensor.read_torque

    def timed_read():
        s = read()
        if s is not None:
            reads.append((time.monotonic(), s.t_s + origin))
        return s
    sensor.read_torque = timed_read
    rig = _Rig(wheel, sensor, clock, cycle_hz)
    control_reads: list[int] = []
    b2 = cfg.wheel.beta2_nm
    try:
        rig.start()
        loop = BenchPhase(rig, _phase_config(cfg, "offset_dither"))
        sample = loop.sample

        def marked_sample(*a):
            n = len(reads)
            out = sample(*a)
            if len(reads) > n:
                control_reads.append(len(reads) - 1)
            return out
        loop.sample = marked_sample
        loop.run(seconds, lambda t, w: 1.5 * b2 * math.sin(2.0 * math.pi * (t - loop.t0) / 120.0))
        loop.zero()
        counters, fault, wheel_fault = dict(sensor.counters), sensor.fault, wheel.fault
        unexpected = wheel.counters["unexpected"]
        syncs = wheel.counters["sync_tx"]
    finally:
        rig.close()
        node.stop()
        notifier.stop()
        drive.stop()
        drive_bus.shutdown()
        sniff_bus.shutdown()
    sync = np.asarray(sniffer.sync[:syncs]) - wall_minus_mono          # monotonic
    tpdo = np.asarray(sniffer.tpdo) - wall_minus_mono
    idx = np.searchsorted(sync, tpdo, side="right") - 1
    ok = idx >= 0
    wire = tpdo[ok] - sync[idx[ok]]
    r = np.asarray(reads)
    read_at, arrived = (r[:, 0], r[:, 1]) if r.size else (np.zeros(0), np.zeros(0))
    j = np.searchsorted(sync, arrived, side="right") - 1
    okj = j >= 0
    to_driver = arrived[okj] - sync[j[okj]]
    to_loop = read_at[okj] - sync[j[okj]]
    ci = np.asarray([i for i in control_reads if okj[i]], dtype=int)
    to_flight = read_at[ci] - sync[j[ci]] if ci.size else np.zeros(0)
    return {
        "seconds": seconds, "cycle_hz": cycle_hz, "syncs": int(sync.size),
        "sync_to_tpdo_wire_s": _stats(wire), "sync_to_driver_s": _stats(to_driver),
        "sync_to_bench_loop_s": _stats(to_loop), "sync_to_flight_code_s": _stats(to_flight),
        "lost_samples": int(sync.size - np.unique(idx[ok]).size),
        "counters": counters, "fault": fault, "wheel_fault": wheel_fault, "wheel_unexpected": unexpected,
        "python": sys.version.split()[0], "cpus": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--cycle-hz", type=float, default=100.0)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    res = run(a.seconds, a.cycle_hz)
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    ms = lambda v: f"{v * 1e3:8.3f}"  # noqa: E731
    print(f"CiA 404 sensor at {res['cycle_hz']:g} Hz (one TPDO per SYNC), {res['seconds']:g} s, {res['syncs']} SYNCs "
          f"(python {res['python']}, {res['cpus']} cpus)")
    print(f"{'latency (ms)':34s} {'median':>8s} {'p99':>8s} {'max':>8s}")
    for key, label in (("sync_to_tpdo_wire_s", "SYNC -> sensor TPDO on the wire"),
                       ("sync_to_driver_s", "SYNC -> sample in the driver"),
                       ("sync_to_bench_loop_s", "SYNC -> bench loop (every tick)"),
                       ("sync_to_flight_code_s", "SYNC -> flight code (control tick)")):
        s = res[key]
        print(f"{label:34s} {ms(s['median'])} {ms(s['p99'])} {ms(s['max'])}")
    c = res["counters"]
    print(f"lost samples {res['lost_samples']}; frames {c['frames']}, malformed {c['malformed']}, "
          f"timeouts {c['timeouts']}, overwritten {c['overwritten']}; sensor fault {res['fault']}, wheel fault "
          f"{res['wheel_fault']}, wheel unexpected frames {res['wheel_unexpected']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
