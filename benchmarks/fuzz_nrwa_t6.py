"""Fuzz the NRWA-T6 codec, emulator and driver (run on demand, not part of the tests).

    python benchmarks/fuzz_nrwa_t6.py [--n 100000] [--timeout 5] [--seed 1]

Three campaigns of ``--n`` inputs each, on a virtual clock:

``device``: byte strings into ``sim.nrwa_t6_device.NrwaT6Device.handle_bytes``: valid telecommands with
random data (any command code, any length), the same mutated (bit flips, inserted, deleted or replaced
bytes, the framing cut), and garbage. Checked: no exception, the emulator's decoder counts every frame
as a request, a foreign frame, one ignored while unpowered (a TRIP-LCL: then power-cycled) or a bad one.

``driver``: one ``drivers.nrwa_t6.NrwaT6Wheel`` booted against the emulator, then one poll per input with
the wheel's reply bytes replaced by a mutation of them, by garbage or by nothing. Checked: no exception
out of the cycle (``cycle_errors``, ``internal_errors``), the tach sample's status is one of the
enumeration's.

``payloads``: random byte strings (0-40 bytes) into every payload parser; only ``T6ProtocolError`` may
come out. Counted per campaign: inputs, ``escapes`` and ``hangs`` (an input still running after
``--timeout`` wall seconds, stopped by SIGALRM).
"""
from __future__ import annotations

import argparse
import logging
import random
import signal
import sys

from rwdither.drivers import nrwa_t6 as t6
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import SampleStatus, WheelCommand
from rwdither.sim.nrwa_t6_device import NrwaT6Device


class Hang(Exception):
    pass


def _alarm(*_a):
    raise Hang


def mutate(rng: random.Random, b: bytes) -> bytes:
    b = bytearray(b)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(5)
        if op == 0 and b:
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            b.insert(rng.randint(0, len(b)), rng.choice((0xC0, 0xDB, 0xDC, 0xDD, rng.randrange(256))))
        elif op == 2 and b:
            del b[rng.randrange(len(b))]
        elif op == 3 and b:
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif b:
            b = b[:rng.randrange(len(b))]
    return bytes(b)


def telecommand(rng: random.Random) -> bytes:
    data = bytes(rng.randrange(256) for _ in range(rng.choice((0, 1, 4, 5, rng.randrange(40)))))
    from rwdither.drivers.nsp import encode_packet
    return encode_packet(rng.choice((0x01, 0x01, 0x02, 0x81)), 0x11, rng.randrange(32), rng.random() < 0.9,
                         rng.random() < 0.1, data, ack_bit=0x20)


def run(campaign: str, n: int, timeout_s: float, rng: random.Random) -> dict:
    wp = config.load().wheel
    out = {"inputs": 0, "escapes": 0, "hangs": 0}
    dev = NrwaT6Device(None, wp, rate_rad_s=3.0)
    w = clk = None
    if campaign == "driver":
        clk = SimClock()
        tap = dev.loopback(clk)

        class Mangle:
            realtime = False
            mode = "pass"

            def write(self, data):
                tap.write(data)

            def read(self, timeout_s):
                got = tap.read(timeout_s)
                m = Mangle.mode
                return got if m == "pass" else b"" if m == "silent" else mutate(rng, got) if m == "mutate" \
                    else bytes(rng.randrange(256) for _ in range(rng.randrange(64)))

            def drain(self):
                return tap.drain()

            def close(self):
                pass

        w = t6.NrwaT6Wheel(t6.params({"port": "fuzz", "torque_limit_nm": 0.2}), config.load().tach_format(), clk,
                           threaded=False, transport=Mangle())
        w.start()
        w.write_command(WheelCommand(0.0, 0.05, 1))
    for k in range(n):
        out["inputs"] += 1
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
        try:
            if campaign == "device":
                kind = rng.randrange(3)
                b = telecommand(rng)
                b = b if kind == 0 else mutate(rng, b) if kind == 1 else bytes(rng.randrange(256)
                                                                                for _ in range(rng.randrange(64)))
                dev.handle_bytes(b, 1e-3 * k)
                c = dev.decoder.counters
                if (c["frames"] != dev.counters["requests"] + dev.counters["foreign"] + dev.counters["unpowered"]
                        or c["internal_errors"]):
                    out["escapes"] += 1
                if dev.lcl_tripped:
                    dev.power_cycle()
            elif campaign == "driver":
                Mangle.mode = rng.choice(("pass", "mutate", "garbage", "silent"))
                w.cycle_once((k + 1) * 0.02)
                if w.fault:
                    w.clear_fault()
                if w.read_tach().status not in SampleStatus:
                    out["escapes"] += 1
            else:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(41)))
                for fn in (t6.unpack_command, t6.unpack_standard, t6.unpack_diag_general, t6.unpack_mask,
                           t6.unpack_word):
                    try:
                        fn(data)
                    except t6.T6ProtocolError:
                        pass
        except Hang:
            out["hangs"] += 1
        except Exception:  # noqa: BLE001 - an escape is what this counts
            out["escapes"] += 1
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
    if w is not None:
        out["escapes"] += w.counters["cycle_errors"] + w.counters["internal_errors"]
        w.stop()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="inputs per campaign")
    ap.add_argument("--timeout", type=float, default=5.0, help="wall seconds before an input counts as a hang")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    logging.disable(logging.CRITICAL)
    signal.signal(signal.SIGALRM, _alarm)
    bad = 0
    for campaign in ("payloads", "device", "driver"):
        r = run(campaign, a.n, a.timeout, random.Random(a.seed))
        print(f"{campaign}: {r}", flush=True)
        bad += r["escapes"] + r["hangs"]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
