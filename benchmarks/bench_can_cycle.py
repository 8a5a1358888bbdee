"""Timing of the threaded 100 Hz CAN wheel cycle and the 5 Hz flight loop against the simulated drive.

Runs ``CanopenWheel`` (threaded, ``MonotonicClock``) against ``SimCia402Drive`` on a python-can
``virtual`` bus for ``--seconds`` (default 600), with the bench's own ``tools.bench.BenchPhase`` on
top in real time: it ticks at the drive cycle, runs the flight code (case ``offset_dither``) every
``cycle_hz / controller.rate_hz`` ticks under a slow torque request through zero rate, and writes
its commands to the driver, which holds them between control cycles and adds the electronics
dither. A third bus sniffs the wire. Reports, from the send timestamps of the frames:

* SYNC period jitter: SYNC-to-SYNC interval minus the nominal period (median of |dev|, p99, max);
* SYNC-to-TPDO latency: time from each SYNC to the TPDO1 answering it (median, p99, max);
* missed cycles: SYNC gaps longer than 1.5 periods, the driver's ``overruns`` counter, TPDOs
  missing, and the driver's fault (none expected);

and, from the flight loop:

* deadline slips: control cycles the loop skipped because it woke later than one drive period
  after their deadline (``BenchPhase.control_slips``), and drive ticks skipped (``slips``);
* per-cycle lag of the control cycles: time from each control deadline to the command reaching
  the driver (wake-up lateness + reading the drive + the flight step), median, p99, max.

    python benchmarks/bench_can_cycle.py --seconds 60 [--json]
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
from rwdither.drivers import cia402 as C  # noqa: E402
from rwdither.drivers.canopen_wheel import CanopenWheel, can_params  # noqa: E402
from rwdither.fsw import config  # noqa: E402
from rwdither.fsw.clock import MonotonicClock  # noqa: E402
from rwdither.harness.bench import BenchPhase, Rig, _phase_config  # noqa: E402
from rwdither.sim.cia402_drive import SimCia402Drive  # noqa: E402


class _Sniffer(can.Listener):
    def __init__(self, node_id: int) -> None:
        self.sync: list[float] = []
        self.tpdo: list[float] = []
        self._tpdo_id = C.COB_TPDO1 + node_id

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == C.COB_SYNC:
            self.sync.append(msg.timestamp)
        elif msg.arbitration_id == self._tpdo_id:
            self.tpdo.append(msg.timestamp)


def _stats(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x)),
            "n": int(x.size)}


def host_baseline(seconds: float, period_s: float) -> dict[str, float]:
    """Lateness of a bare sleep loop on absolute deadlines: what the host itself allows."""
    late = []
    t_next = time.monotonic()
    end = t_next + seconds
    while t_next < end:
        t_next += period_s
        d = t_next - time.monotonic()
        if d > 0:
            time.sleep(d)
        late.append(time.monotonic() - t_next)
    return _stats(np.asarray(late))


class _TimedRig(Rig):
    """The bench's real-time rig around an already built threaded ``CanopenWheel``, recording
    when each control cycle's command reaches the driver relative to its deadline."""

    def __init__(self, wheel: CanopenWheel, clock: MonotonicClock, drive_hz: float) -> None:
        self.backend, self.sensor, self.clock = wheel, None, clock
        self.drive_hz, self.lockstep = drive_hz, False
        self.loops = None
        self.command_lag_s: list[float] = []
        write = wheel.write_command

        def timed_write(cmd) -> None:
            write(cmd)
            if self.last_tick_s is not None:
                self.command_lag_s.append(clock.now_s() - self.last_tick_s)
        wheel.write_command = timed_write       # instance attribute: only this rig's writes are timed


def run(seconds: float, cycle_hz: float = 100.0) -> dict:
    canopen.Network.NOTIFIER_CYCLE = 0.05
    cfg = config.load()
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    mk = lambda: can.Bus(interface="virtual", channel=ch, receive_own_messages=False)  # noqa: E731
    drive_bus, sniff_bus = mk(), mk()
    node = 5
    drive = SimCia402Drive(drive_bus, node, cfg.wheel, cycle_hz=cycle_hz)
    drive.start()
    sniffer = _Sniffer(node)
    notifier = can.Notifier(sniff_bus, [sniffer], timeout=0.05)
    params = can_params({"channel": ch, "node_id": node, "cycle_hz": cycle_hz,
                         "rated_torque_nm": cfg.wheel.motor_torque_limit_nm,
                         "torque_limit_nm": cfg.wheel.motor_torque_limit_nm})
    clock = MonotonicClock()
    wheel = CanopenWheel(params, cfg.tach_format(), clock, threaded=True)
    rig = _TimedRig(wheel, clock, cycle_hz)
    b2 = cfg.wheel.beta2_nm
    try:
        wheel.start()
        loop = BenchPhase(rig, _phase_config(cfg, "offset_dither"))
        # a slow torque request around zero: the wheel passes through zero rate every half period
        # (compensation, the window and the electronics dither all exercised)
        loop.run(seconds, lambda t, w: 1.5 * b2 * math.sin(2.0 * math.pi * (t - loop.t0) / 120.0))
        loop.zero()
        counters = dict(wheel.counters)
        fault = wheel.fault
        mode = loop.fsw.mode.name
    finally:
        wheel.stop()
        notifier.stop()
        drive.stop()
        drive_bus.shutdown()
        sniff_bus.shutdown()
    period = 1.0 / cycle_hz
    baseline = host_baseline(min(10.0, max(1.0, seconds / 10.0)), period)
    # the two SYNCs of the orderly stop are not part of the cycle
    sync = np.asarray(sniffer.sync[:counters["sync_tx"]])
    tpdo = np.asarray(sniffer.tpdo)
    dt = np.diff(sync)
    jitter = np.abs(dt - period)
    # each TPDO answers the latest SYNC before it
    idx = np.searchsorted(sync, tpdo, side="right") - 1
    ok = idx >= 0
    latency = tpdo[ok] - sync[idx[ok]]
    answered = np.unique(idx[ok]).size
    lag = np.asarray(rig.command_lag_s[:len(loop.records)])     # not the final zero-torque write
    return {
        "seconds": seconds, "cycle_hz": cycle_hz, "cycles": counters["cycles"],
        "period_jitter_s": _stats(jitter), "sync_interval_s": _stats(dt),
        "sync_to_tpdo_latency_s": _stats(latency),
        "missed": {"sync_gaps_over_1p5_periods": int(np.sum(dt > 1.5 * period)),
                   "overruns": counters["overruns"], "syncs_unanswered": int(sync.size - answered),
                   "tpdo_timeouts": counters["tpdo_timeouts"]},
        "host_sleep_lateness_s": baseline,
        "control_loop": {"rate_hz": cfg.controller.rate_hz, "cycles": len(loop.records),
                         "deadline_slips": loop.control_slips, "tick_slips": loop.slips,
                         "ticks": len(loop.hr), "command_lag_s": _stats(lag), "max_tick_lag_s": loop.max_lag_s,
                         "faults": loop.faults, "mode": mode,
                         "rate_range_rad_s": [min((h["rate_rad_s"] for h in loop.hr), default=0.0),
                                              max((h["rate_rad_s"] for h in loop.hr), default=0.0)]},
        "fault": fault, "python": sys.version.split()[0], "cpus": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--cycle-hz", type=float, default=100.0)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    res = run(a.seconds, a.cycle_hz)
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    ms = lambda v: f"{v * 1e3:8.3f}"  # noqa: E731
    print(f"CAN wheel cycle {res['cycle_hz']:g} Hz, {res['seconds']:g} s, {res['cycles']} cycles "
          f"(python {res['python']}, {res['cpus']} cpus)")
    print(f"{'metric (ms)':28s} {'median':>8s} {'p99':>8s} {'max':>8s}")
    cl = res["control_loop"]
    rows = [(res["host_sleep_lateness_s"], "host: bare sleep lateness"),
            (res["period_jitter_s"], "|SYNC period - nominal|"), (res["sync_interval_s"], "SYNC interval"),
            (res["sync_to_tpdo_latency_s"], "SYNC -> TPDO1 latency"),
            (cl["command_lag_s"], f"{cl['rate_hz']:g} Hz loop: command lag")]
    for s, label in rows:
        print(f"{label:28s} {ms(s['median'])} {ms(s['p99'])} {ms(s['max'])}")
    m = res["missed"]
    print(f"missed: {m['sync_gaps_over_1p5_periods']} SYNC gaps > 1.5 T, {m['overruns']} overrun periods, "
          f"{m['syncs_unanswered']} SYNCs unanswered, {m['tpdo_timeouts']} TPDO timeouts; fault: {res['fault']}")
    print(f"{cl['rate_hz']:g} Hz flight loop: {cl['cycles']} control cycles, {cl['deadline_slips']} deadline slips, "
          f"{cl['tick_slips']} of {cl['ticks'] + cl['tick_slips']} drive ticks skipped, max tick lag "
          f"{cl['max_tick_lag_s'] * 1e3:.1f} ms, {cl['faults']} faulted cycles, mode {cl['mode']}, "
          f"rate {cl['rate_range_rad_s'][0]:+.2f}..{cl['rate_range_rad_s'][1]:+.2f} rad/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
