"""Fuzz the rw4-12 emulator and driver with mutated frames (run on demand, not part of the tests).

    python benchmarks/fuzz_rw4_12.py [--n 100000] [--seed 1]

Each input is a valid frame of the dialect (a request for the emulator, a reply for the driver),
mutated: bit flips, inserted, deleted or replaced bytes, truncation, random bytes, or left as is.
``emulator``: ``Rw412WheelDevice.handle_bytes`` (booted) on the input; counted: escapes (an
exception), and inputs where a reply count does not match the polled requests to the wheel.
``driver``: one ``Rw412Wheel`` cycle against a wheel that answers every request with the input
(lockstep); counted: escapes (an exception, or ``cycle_errors``/``internal_errors``), and
readings accepted whose value is not finite. Printed: inputs, escapes and mismatches per target.
"""
from __future__ import annotations

import argparse
import logging
import math
import random
import sys

from rwdither.drivers import rw4_12 as rw
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import WheelCommand
from rwdither.sim.rw4_12_device import Rw412WheelDevice


def mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    kind = rng.randrange(7)
    if kind == 0 and b:
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    elif kind == 1:
        b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
    elif kind == 2 and b:
        del b[rng.randrange(len(b))]
    elif kind == 3 and b:
        b[rng.randrange(len(b))] = rng.choice((0xC0, 0xDB, 0xDC, 0xDD, rng.randrange(256)))
    elif kind == 4:
        b = b[:rng.randrange(len(b) + 1)]
    elif kind == 5:
        b = bytearray(rng.randbytes(rng.randrange(40)))
    return bytes(b)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    logging.disable(logging.CRITICAL)
    rng = random.Random(a.seed)
    cfg = config.load()
    requests = [rw.encode_request(0x20, 0x11, rw.Command.PING), rw.encode_request(0x20, 0x11, rw.Command.INIT,
                                                                                   rw.init_data()),
                rw.encode_request(0x20, 0x11, rw.Command.READ_FILE, b"\x15"),
                rw.encode_request(0x20, 0x11, rw.Command.WRITE_FILE, rw.write_file_data(rw.Mode.TORQUE, 0.02))]
    replies = [rw.encode_reply(0x11, 0x20, rw.Command.READ_FILE, True, rw.file_reply_data(0x15, 1.5)),
               rw.encode_reply(0x11, 0x20, rw.Command.READ_FILE, True, rw.file_reply_data(0x1F, 0.1)),
               rw.encode_reply(0x11, 0x20, rw.Command.WRITE_FILE, True, rw.write_file_data(rw.Mode.TORQUE, 0.02)),
               rw.encode_reply(0x11, 0x20, rw.Command.WRITE_FILE, False, b"")]
    # emulator
    dev = Rw412WheelDevice(None, cfg.wheel)
    dev.handle_bytes(requests[1], 0.0)
    esc = bad = 0
    for k in range(a.n):
        before = dict(dev.counters)
        data = mutate(rng, rng.choice(requests))
        try:
            out = dev.handle_bytes(data, 1e-3 * (k + 1))
        except Exception:  # noqa: BLE001 - counted
            esc += 1
            continue
        n_rep = len(rw.decoder().feed(out)) if out else 0
        if n_rep != dev.counters["replies"] - before["replies"]:
            bad += 1
    print(f"emulator: {a.n} inputs, {esc} escapes, {bad} reply-count mismatches")
    # driver
    clk = SimClock()
    real = Rw412WheelDevice(None, cfg.wheel)
    tap = real.loopback(clk)
    p = rw.Rw412Params.from_mapping({"port": "loopback", "torque_limit_nm": 0.2, "max_consecutive_errors": 10_000,
                                     "silent_timeout_s": 1e9})
    w = rw.Rw412Wheel(p, cfg.tach_format(), clk, threaded=False, transport=tap)
    w.start()
    w.write_command(WheelCommand(0.0, 0.02, 1))
    current: list[bytes] = [b""]
    real.handle_bytes = lambda data, t_s: current[0]
    esc = nonfinite = 0
    for k in range(a.n):
        current[0] = mutate(rng, rng.choice(replies))
        try:
            w.cycle_once(0.02 * (k + 1))
        except Exception:  # noqa: BLE001 - counted
            esc += 1
        if not math.isfinite(w.drive_rate_rad_s):
            nonfinite += 1
    esc += w.counters["cycle_errors"] + w.counters["internal_errors"]
    print(f"driver: {a.n} inputs, {esc} escapes, {nonfinite} non-finite readings accepted; "
          f"acks {w.counters['acks']}, nacks {w.counters['nacks']}, crc {w.counters['crc_errors']}, "
          f"bad payloads {w.counters['bad_payloads']}, timeouts {w.counters['timeouts']}")
    return 0 if esc == 0 and bad == 0 and nonfinite == 0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
