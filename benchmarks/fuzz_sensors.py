"""Fuzz the Modbus and ASCII torque-sensor parsers (run on demand, not part of the tests).

    python benchmarks/fuzz_sensors.py [--n 100000] [--only modbus,ascii] [--timeout 5] [--seed 1]

``modbus``: the real driver (``drivers.modbus_sensor.ModbusTorqueSensor``, lockstep, pymodbus's
serial client and RTU framer) polls a ``sim.modbus_sensor_device.ScriptedModbusLine`` on a virtual
clock, one input per poll. Poll k's good reply carries k as its int32 value, so a reading names the
poll whose reply it was. Each input is one class of answer: ``good``; ``function`` (a CRC-valid
reply with another function code, 0x03 to the 0x04 read among them); ``byte_count``, ``unit`` (the
same, another byte count or unit); ``late`` (the good reply 1.02-1.98 x timeout_s after its
request, the busy device missing requests meanwhile); ``garbage`` (random bytes, half of them with
a valid CRC); ``truncated``; ``mutated`` (bit flips, inserted, deleted or replaced bytes);
``noisy`` (random bytes a little before the good reply); ``silent``. Counted per class: inputs,
readings served, ``escapes`` (an exception out of ``poll``/``read_torque``), ``stale`` (a
reading that is not from the good reply to its own poll arriving unchanged in its window: a late
reply, a mismatched or mutated one, or another poll's value), ``hangs`` (an input still
running after ``--timeout`` wall seconds, stopped by SIGALRM), and the longest poll on the virtual
clock.

``ascii``: ``drivers.ascii_sensor.LineDecoder`` (the default pattern with ``max_line_bytes``
4096, and the custom pattern of docs/torque_sensor.md with 256) fed mutated lines: long digit runs
(up to 4095), nested and repeated numbers, exponent chains, white-space runs, garbage bytes,
over-long lines, lost terminators. Counted per class: inputs, accepted lines, escapes, hangs and
the slowest line's parse time (wall clock: the number to watch, not asserted).
"""
from __future__ import annotations

import argparse
import logging
import random
import signal
import struct
import sys
import time
from collections import defaultdict
from contextlib import contextmanager

from rwdither.drivers.ascii_sensor import LineDecoder
from rwdither.drivers.modbus_sensor import ModbusTorqueSensor, build_request, load_params, with_crc
from rwdither.fsw.clock import SimClock
from rwdither.sim.modbus_sensor_device import ScriptedModbusLine, scripted_line

UNIT, FC, T_S = 7, 0x04, 0.05
MODBUS_CLASSES = ("good", "function", "byte_count", "unit", "late", "garbage", "truncated", "mutated", "noisy",
                  "silent")
ASCII_CLASSES = ("digit_run", "nested", "exponents", "whitespace", "garbage", "overlong", "merged", "mutated")


class Hang(Exception):
    pass


@contextmanager
def alarm(timeout_s: float):
    def on_alarm(signum, frame):
        raise Hang()
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def good_reply(k: int) -> bytes:
    return with_crc(bytes([UNIT, FC, 4]) + struct.pack(">i", k))


def mutate(b: bytes, rng: random.Random) -> bytes:
    f = bytearray(b)
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(4)
        if op == 0 and f:
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        elif op == 1 and f:
            f[rng.randrange(len(f))] = rng.randrange(256)
        elif op == 2:
            f.insert(rng.randrange(len(f) + 1), rng.randrange(256))
        elif f:
            del f[rng.randrange(len(f))]
    return bytes(f)


class ModbusScript:
    """The device: answers poll k as ``plan[k]`` says; records what each poll was sent."""

    def __init__(self, rng: random.Random) -> None:
        self.rng = rng
        self.kind = "good"
        self.k = 0
        self.busy_until_s = -1.0
        self.sent: bytes | None = None       # the bytes delivered for the current poll
        self.intact = False                  # the good reply to this poll reached the line unchanged
        self.line: ScriptedModbusLine | None = None

    def respond(self, request: bytes, t_s: float) -> list[tuple[float, bytes]]:
        assert request == build_request(UNIT, FC, 0, 2)
        if t_s < self.busy_until_s:
            return []
        rng, k, kind = self.rng, self.k, self.kind
        good = good_reply(k)
        d = rng.uniform(0.0005, 0.01)
        if kind == "good":
            out = good
        elif kind == "function":
            fc = rng.choice([0x03, 0x03, 0x01, 0x02, 0x05, 0x06, 0x10, 0x17, 0x2B, 0x83, 0x84, rng.randrange(256)])
            fc = 0x03 if fc == FC else fc
            out = with_crc(bytes([UNIT, fc, 4]) + struct.pack(">i", k))
        elif kind == "byte_count":
            n = rng.choice([0, 1, 2, 3, 5, 6, 8, rng.randrange(256)])
            n = 5 if n == 4 else n               # 4 data bytes are a good reply's (with a wrong value)
            out = with_crc(bytes([UNIT, FC, n]) + rng.randbytes(min(n, 250)))
        elif kind == "unit":
            out = with_crc(bytes([rng.choice([0, UNIT - 1, UNIT + 1, 247, rng.randrange(256)]) or 1, FC, 4])
                           + struct.pack(">i", k))
            if out[0] == UNIT:
                out = with_crc(bytes([UNIT + 1]) + out[1:-2])
        elif kind == "late":
            delay = rng.uniform(1.02, 1.98) * T_S
            self.busy_until_s = t_s + delay
            self.sent = good
            return [(delay, good)]
        elif kind == "garbage":
            out = rng.randbytes(rng.randint(1, 40))
            if rng.random() < 0.5:
                out = with_crc(out)
        elif kind == "truncated":
            out = good[:rng.randrange(len(good))]
        elif kind == "mutated":
            out = mutate(good, rng)
        elif kind == "noisy":
            noise = rng.randbytes(rng.randint(1, 12))
            self.sent, self.intact = noise + good, True
            return [(d * 0.5, noise), (d, good)]
        else:                                    # silent
            out = b""
        self.sent, self.intact = out, out == good
        return [(d, out)] if out else []


def fuzz_modbus(n: int, seed: int, timeout_s: float) -> dict:
    rng = random.Random(seed)
    clock = SimClock(0.0)
    script = ModbusScript(rng)
    line = ScriptedModbusLine(clock, script.respond)
    script.line = line
    stats = {c: defaultdict(int) for c in MODBUS_CLASSES}
    worst_poll_s = 0.0
    stale_examples: list[str] = []
    with scripted_line(line, clock) as url:
        p = load_params({"port": url, "unit_id": UNIT, "function": "input", "register": 0, "data_type": "int32",
                         "timeout_s": T_S, "stale_after_s": 1.0})
        drv = ModbusTorqueSensor(p, clock, threaded=False)
        drv.start()
        try:
            for k in range(n):
                kind = MODBUS_CLASSES[rng.randrange(len(MODBUS_CLASSES))]
                st = stats[kind]
                st["inputs"] += 1
                script.k, script.kind, script.sent, script.intact = k, kind, None, False
                sample = None
                t0 = clock.now_s()
                try:
                    with alarm(timeout_s):
                        before = drv.counters["requests"]
                        while drv.counters["requests"] == before:
                            drv.poll()
                            if drv.counters["requests"] == before:
                                clock.advance(0.001)
                        sample = drv.read_torque()
                except Hang:
                    st["hangs"] += 1
                    continue
                except Exception as e:          # noqa: BLE001 - the point: count what escapes
                    st["escapes"] += 1
                    if st["escapes"] <= 3:
                        print(f"  escape ({kind}): {e!r}", file=sys.stderr)
                    continue
                worst_poll_s = max(worst_poll_s, clock.now_s() - t0)
                if sample is None:
                    continue
                st["served"] += 1
                if not script.intact or sample.torque_nm != k:
                    st["stale"] += 1
                    if len(stale_examples) < 5:
                        stale_examples.append(f"poll {k} ({kind}): sent {script.sent!r}, served {sample}")
        finally:
            drv.stop()
    return {"classes": stats, "worst_poll_s": worst_poll_s, "counters": dict(drv.counters),
            "stale_examples": stale_examples}


def ascii_line(kind: str, rng: random.Random) -> bytes:
    num = f"{rng.uniform(-2, 2):+.6f}"
    if kind == "digit_run":
        run = "".join(rng.choice("0123456789") for _ in range(rng.choice([33, 100, 1000, 4000, 4095])))
        return rng.choice([run, run + "x", "+" + run + " N.m OK", "0." + run, run + "." + run[:40], run + " "])
    if kind == "nested":
        depth = rng.randint(1, 200)
        return "(" * depth + num + ")" * depth + rng.choice(["", " N.m OK", "x"])
    if kind == "exponents":
        return num + "".join(rng.choice(["e", "E", "e+", "e-"]) + str(rng.randint(0, 99))
                             for _ in range(rng.randint(1, 500)))
    if kind == "whitespace":
        return num + " " * rng.randint(1, 4000) + rng.choice(["N.m", "OK", "x", "N.m" + " " * 2000 + "OKx"])
    if kind == "garbage":
        return rng.randbytes(rng.randint(0, 200)).decode("latin-1")
    if kind == "overlong":
        return (num + " N.m OK ") * rng.randint(200, 800)
    if kind == "merged":
        return "".join(num + " N.m OK" for _ in range(rng.randint(2, 300)))
    b = bytearray((num + " N.m OK").encode())
    for _ in range(rng.randint(1, 6)):
        b.insert(rng.randrange(len(b) + 1), rng.choice(b"0123456789.+-eE N"))
    return b.decode("latin-1")


def fuzz_ascii(n: int, seed: int, timeout_s: float) -> dict:
    rng = random.Random(seed)
    decoders = {
        "default": LineDecoder(unit="N.m", max_line_bytes=4096),
        "custom": LineDecoder(r"T=(?P<value>\S+);S=(?P<status>\d)", b"\r\n", ok_status=("0",), max_line_bytes=256),
    }
    stats = {c: defaultdict(int) for c in ASCII_CLASSES}
    worst = {c: 0.0 for c in ASCII_CLASSES}
    times: list[float] = []
    for i in range(n):
        kind = ASCII_CLASSES[rng.randrange(len(ASCII_CLASSES))]
        st = stats[kind]
        st["inputs"] += 1
        text = ascii_line(kind, rng)
        name = "custom" if i % 4 == 3 else "default"
        if name == "custom":
            text = f"T={text};S=0"
        data = text.encode("latin-1") + b"\r\n"
        dec = decoders[name]
        try:
            with alarm(timeout_s):
                t0 = time.perf_counter()
                out = dec.feed(data)
                dt = time.perf_counter() - t0
        except Hang:
            st["hangs"] += 1
            dec.reset(synced=True)
            continue
        except Exception as e:                  # noqa: BLE001 - the point: count what escapes
            st["escapes"] += 1
            if st["escapes"] <= 3:
                print(f"  escape ({kind}): {e!r}", file=sys.stderr)
            dec.reset(synced=True)
            continue
        worst[kind] = max(worst[kind], dt)
        times.append(dt)
        st["accepted"] += len(out)
    times.sort()
    p999 = times[int(0.999 * (len(times) - 1))] if times else 0.0
    median = times[len(times) // 2] if times else 0.0
    return {"classes": stats, "worst_line_s": worst, "p999_line_s": p999, "median_line_s": median,
            "counters": {k: dict(d.counters) for k, d in decoders.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="inputs per campaign")
    ap.add_argument("--only", default="modbus,ascii", help="campaigns, comma separated: modbus, ascii")
    ap.add_argument("--timeout", type=float, default=5.0, help="wall seconds before an input counts as a hang")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    logging.getLogger("rwdither").setLevel(logging.ERROR)    # the drivers' throttled warnings
    bad = 0
    for name in [s.strip() for s in args.only.split(",") if s.strip()]:
        t0 = time.perf_counter()
        if name == "modbus":
            r = fuzz_modbus(args.n, args.seed, args.timeout)
            print(f"modbus: {args.n} polls in {time.perf_counter() - t0:.1f} s, longest poll "
                  f"{r['worst_poll_s'] * 1e3:.1f} ms (virtual clock; timeout_s {T_S * 1e3:.0f} ms)")
            print(f"  {'class':<11} {'inputs':>7} {'served':>7} {'escapes':>7} {'stale':>6} {'hangs':>6}")
            for c, st in r["classes"].items():
                print(f"  {c:<11} {st['inputs']:>7} {st['served']:>7} {st['escapes']:>7} {st['stale']:>6} "
                      f"{st['hangs']:>6}")
                bad += st["escapes"] + st["stale"] + st["hangs"]
            tot = {k: sum(st[k] for st in r["classes"].values()) for k in ("inputs", "escapes", "stale", "hangs")}
            print(f"  total: {tot['inputs']} inputs, {tot['escapes']} escapes, {tot['stale']} stale serves, "
                  f"{tot['hangs']} hangs")
            print("  driver counters: " + ", ".join(f"{k} {v}" for k, v in r["counters"].items() if v))
            for ex in r["stale_examples"]:
                print("  stale: " + ex)
        elif name == "ascii":
            r = fuzz_ascii(args.n, args.seed, args.timeout)
            print(f"ascii: {args.n} lines in {time.perf_counter() - t0:.1f} s")
            print(f"  {'class':<11} {'inputs':>7} {'accepted':>8} {'escapes':>7} {'hangs':>6} {'max parse':>10}")
            for c, st in r["classes"].items():
                print(f"  {c:<11} {st['inputs']:>7} {st['accepted']:>8} {st['escapes']:>7} {st['hangs']:>6} "
                      f"{r['worst_line_s'][c] * 1e3:>8.3f} ms")
                bad += st["escapes"] + st["hangs"]
            tot = {k: sum(st[k] for st in r["classes"].values()) for k in ("inputs", "escapes", "hangs")}
            print(f"  total: {tot['inputs']} inputs, {tot['escapes']} escapes, {tot['hangs']} hangs, max per-line "
                  f"parse {max(r['worst_line_s'].values()) * 1e3:.3f} ms (median {r['median_line_s'] * 1e6:.1f} us, "
                  f"99.9 % within {r['p999_line_s'] * 1e3:.3f} ms; wall clock, the machine's load included)")
            for k, c in r["counters"].items():
                print(f"  {k} decoder: " + ", ".join(f"{n} {v}" for n, v in c.items() if v))
        else:
            ap.error(f"unknown campaign {name!r}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
