"""Fuzz the bounded CAN-log reader with mutated logs (run on demand, not part of the tests).

    python benchmarks/fuzz_can_logs.py [--n 100000] [--formats blf,blf0,asc,log,trc,csv]
                                       [--timeout 5] [--seed 1] [--raw]

Small logs are written with python-can's own writers (``blf`` zlib-compressed, ``blf0``
uncompressed), then mutated (byte flips, stamped 16/32-bit fields such as 0 and 0xFFFFFFFF,
inserted/deleted runs, truncation) and read to the end with ``ground.can_logs.open_can_log``
(``--raw``: with plain ``can.LogReader``, the unbounded reader, for comparison). Each file is
classed as ``ok`` (frames), ``refused`` (``CanLogError``), ``other`` (any other exception: a bug
in the bounded reader), or ``hang`` (still reading after ``--timeout`` s, stopped by SIGALRM).
Prints per-format counts, the slowest file's time, the most reader log records one file made,
and writes the first few ``other``/``hang`` files to ``--keep DIR``.
"""
from __future__ import annotations

import argparse
import logging
import random
import signal
import struct
import sys
import tempfile
import time
from pathlib import Path

import can
from rwdither.ground.can_logs import CanLogError, open_can_log

SUFFIX = {"blf": ".blf", "blf0": ".blf", "asc": ".asc", "log": ".log", "trc": ".trc", "csv": ".csv"}


def frames(n: int = 40) -> list[can.Message]:
    out = []
    for k in range(n):
        t = 1000.0 + 0.01 * k
        if k % 3 == 0:
            out.append(can.Message(timestamp=t, arbitration_id=0x080, is_extended_id=False, data=b""))
        elif k % 3 == 1:
            out.append(can.Message(timestamp=t, arbitration_id=0x185, is_extended_id=False,
                                   data=struct.pack("<HiH", 0x0637, -12 * k, k)))
        else:
            out.append(can.Message(timestamp=t, arbitration_id=0x1ABCDE, is_extended_id=True, data=bytes([k] * 3)))
    return out


def write_log(path: Path, fmt: str, msgs: list[can.Message]) -> bytes:
    if fmt == "blf0":
        w = can.BLFWriter(str(path), compression_level=0)
    elif fmt == "blf":
        w = can.BLFWriter(str(path))
    else:
        w = can.Logger(str(path))
    with w:
        for m in msgs:
            w.on_message_received(m)
    return path.read_bytes()


def mutate(b: bytes, rng: random.Random) -> bytes:
    b = bytearray(b)
    for _ in range(rng.randint(1, 4)):
        op = rng.random()
        if not b:
            break
        i = rng.randrange(len(b))
        if op < 0.35:
            b[i] ^= 1 << rng.randrange(8)
        elif op < 0.6:
            v = rng.choice([0, 1, 2, 3, 0xFF, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF, rng.getrandbits(32)])
            j = i & ~3
            if j + 4 <= len(b):
                b[j:j + 4] = struct.pack("<L", v & 0xFFFFFFFF)
        elif op < 0.75:
            j = i & ~1
            if j + 2 <= len(b):
                b[j:j + 2] = struct.pack("<H", rng.choice([0, 1, 2, 3, 0xFFFF, rng.getrandbits(16)]))
        elif op < 0.85:
            b[i:i] = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 16)))
        elif op < 0.95:
            del b[i:i + rng.randint(1, 16)]
        else:
            del b[i:]
    return bytes(b)


class _Alarm(Exception):
    pass


def _on_alarm(signum, frame):
    raise _Alarm()


class _Count(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.n = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.n += 1


def read_all(path: Path, raw: bool) -> int:
    if raw:
        r = can.LogReader(str(path))
        try:
            return sum(1 for _ in r)
        finally:
            r.stop()
    return sum(1 for _ in open_can_log(path))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="mutated files per format")
    ap.add_argument("--formats", default="blf0,blf")
    ap.add_argument("--timeout", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--raw", action="store_true", help="plain can.LogReader (unbounded) instead")
    ap.add_argument("--keep", type=Path, default=None, help="directory for the first few other/hang files")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    counter = _Count()
    root = logging.getLogger()
    root.handlers = [counter]          # count records, print none
    signal.signal(signal.SIGALRM, _on_alarm)
    rng = random.Random(args.seed)
    msgs = frames()
    total_bad = 0
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        for fmt in args.formats.split(","):
            src = td / f"src{SUFFIX[fmt]}"
            good = write_log(src, fmt, msgs)
            res = {"ok": 0, "refused": 0, "other": 0, "hang": 0}
            others: dict[str, int] = {}
            slowest = 0.0
            most_records = 0
            kept = 0
            t_all = time.perf_counter()
            for k in range(args.n):
                data = mutate(good, rng)
                p = td / f"m{SUFFIX[fmt]}"
                p.write_bytes(data)
                counter.n = 0
                t0 = time.perf_counter()
                signal.setitimer(signal.ITIMER_REAL, args.timeout)
                kind = "ok"
                try:
                    read_all(p, args.raw)
                except _Alarm:
                    kind = "hang"
                except CanLogError:
                    kind = "refused"
                except Exception as e:  # noqa: BLE001  (what the fuzz looks for)
                    kind = "other"
                    key = f"{type(e).__name__}: {str(e)[:80]}"
                    others[key] = others.get(key, 0) + 1
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                dt = time.perf_counter() - t0
                slowest = max(slowest, dt)
                most_records = max(most_records, counter.n)
                res[kind] += 1
                if kind in ("other", "hang") and args.keep and kept < 10:
                    args.keep.mkdir(parents=True, exist_ok=True)
                    (args.keep / f"{fmt}-{kind}-{k}{SUFFIX[fmt]}").write_bytes(data)
                    kept += 1
            wall = time.perf_counter() - t_all
            total_bad += res["other"] + res["hang"]
            print(f"{fmt:5s} n={args.n} ok={res['ok']} refused={res['refused']} other={res['other']} "
                  f"hang={res['hang']} slowest={slowest:.3f}s most_log_records={most_records} "
                  f"wall={wall:.1f}s{' (raw can.LogReader)' if args.raw else ''}")
            for key, c in sorted(others.items(), key=lambda kv: -kv[1])[:10]:
                print(f"      other x{c}: {key}")
    return 1 if total_bad else 0


if __name__ == "__main__":
    sys.exit(main())
