"""Command latency on the wire, from a bench's raw CAN log (run on demand on a real-time run's log).

    python benchmarks/wire_latency.py OUT/bench_can.asc [--node 5]

For every control cycle, the time from the TPDO carrying the tach sample (the drive's answer to the
SYNC) to the RPDO carrying the command computed from it. Every SYNC period holds one TPDO and then
one RPDO: on a flight tick the flight cycle's command, sent at once (docs/architecture.md, "The bench:
one tick"); on the other ticks the held command, sent at the start of the next tick, just before its
SYNC. The RPDOs within half a period of their TPDO are the flight cycle's; the script reports their
count (about one tick in N, N = drive rate / control rate), median, p99 and max, and the SYNC-to-TPDO
time (the drive's and the adapter's share).
"""
from __future__ import annotations

import argparse

import can
import numpy as np


def latencies(path: str, node: int = 5) -> tuple[np.ndarray, np.ndarray, int]:
    """-> (TPDO-to-next-RPDO times, SYNC-to-TPDO times, SYNCs) in s."""
    sync, tpdo, rpdo = 0x080, 0x180 + node, 0x200 + node
    t_sync = t_tpdo = None
    cmd, answer = [], []
    n_sync = 0
    with can.LogReader(path) as reader:
        for m in reader:
            if m.arbitration_id == sync:
                t_sync, t_tpdo = m.timestamp, None
                n_sync += 1
            elif m.arbitration_id == tpdo and t_sync is not None and t_tpdo is None:
                t_tpdo = m.timestamp
                answer.append(t_tpdo - t_sync)
            elif m.arbitration_id == rpdo and t_tpdo is not None:
                cmd.append(m.timestamp - t_tpdo)      # this period's RPDO, after its TPDO
                t_tpdo = None
    return np.array(cmd), np.array(answer), n_sync


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="a bench's raw CAN log (bench_can.asc)")
    ap.add_argument("--node", type=int, default=5, help="the drive's node id (default 5)")
    a = ap.parse_args()
    cmd, answer, n_sync = latencies(a.log, a.node)
    period = float(np.median(cmd)) if len(cmd) else 0.0       # most RPDOs: the held one, a tick later
    same_tick = cmd[cmd < 0.5 * period] if period > 0 else cmd
    print(f"SYNC periods: {n_sync}; RPDOs on the tick of their TPDO (flight cycles): {len(same_tick)}")
    for name, v in (("TPDO -> flight RPDO", same_tick), ("SYNC -> TPDO", answer)):
        if len(v) == 0:
            print(f"{name}: none found")
            continue
        ms = 1e3 * v
        print(f"{name}: n={len(v)} median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms, "
              f"max {ms.max():.2f} ms")


if __name__ == "__main__":
    main()
