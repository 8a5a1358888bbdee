"""Fuzz the EDS loader with mutated vendor EDS files (run on demand, not part of the tests).

    python benchmarks/fuzz_eds.py [--n 100000] [--seed 1] [--timeout 10] [--boot-every 0] [--keep DIR]

The sources are the vendor EDS files in ``tests/data/eds`` and ``configs/*.eds``. Each input is one
of them mutated by one class: ``line_delete`` (1-5 lines deleted), ``dup_section`` (a section
repeated, or a key repeated in it), ``bad_value`` (a DefaultValue, LowLimit, ObjectType, SubNumber,
PDOMapping, NrOfEntries ... set to garbage, a huge or a negative number), ``bad_datatype`` (a
DataType or AccessType changed), ``truncate`` (cut anywhere), ``byte_flip`` (1-8 bytes flipped,
non-ASCII included), ``section_delete`` (a whole object section removed), ``empty`` (nothing or
blanks). Each is read by ``drivers.cia402.load_eds`` (the one loader of every EDS path); an
accepted one then builds the emulated drive (``sim.cia402_drive.SimCia402Drive`` on a python-can
``virtual`` bus, its PDOs read as at NMT start, its TPDO data and statusword) and the driver's
object dictionary (``canopen.RemoteNode``, the encoding of the objects the driver writes). Every
``--boot-every`` th accepted input also boots the driver against the emulated drive over the
virtual bus and runs 20 drive cycles (``DriverError``: the drive's defaults refused at boot).

Classes: ``ok`` (accepted and built), ``refused`` (``EdsError``: one line), ``other`` (any other
exception: an escape) and ``hang`` (over ``--timeout`` s, stopped by SIGALRM). Prints per-class
counts, the slowest input, the first few escapes, and keeps their files in ``--keep DIR``.
"""
from __future__ import annotations

import argparse
import logging
import random
import re
import signal
import sys
import tempfile
import time
import uuid
from pathlib import Path

import can
import canopen
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError
from rwdither.drivers.canopen_wheel import CanopenWheel, can_params
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import WheelCommand
from rwdither.sim.cia402_drive import SimCia402Drive

REPO = Path(__file__).resolve().parents[1]
CLASSES = ("line_delete", "dup_section", "bad_value", "bad_datatype", "truncate", "byte_flip", "section_delete",
           "empty")
KEYS = ("DefaultValue", "LowLimit", "HighLimit", "ObjectType", "SubNumber", "PDOMapping", "NrOfEntries",
        "DataType", "AccessType", "ParameterName", "CompactSubObj", "Lines", "NodeID", "Baudrate", "VendorNumber")
GARBAGE = ("", "x", "0x", "-1", "-0x8000", "0xFFFFFFFFFFFFFFFFFF", "99999999999", "1e999", "nan", "$NODEID+",
           "$NODEID+0xZZ", "0x1FFFF", "300", "0x7F", "256", "0b101", " ", "\t0x06", "0x0006 ;c", "ro", "ffff")
DATATYPES = ("0x0001", "0x0002", "0x0003", "0x0004", "0x0005", "0x0006", "0x0007", "0x0008", "0x0009", "0x000A",
             "0x000F", "0x0011", "0x0015", "0x001B", "0x0020", "0x00A0", "0xFFFF", "0", "7", "-3", "bogus")
ACCESS = ("ro", "wo", "rw", "rwr", "rww", "const", "RO", "r", "w", "", "xx")


def sources() -> list[tuple[str, str]]:
    files = sorted((REPO / "tests" / "data" / "eds").glob("*.eds")) + sorted((REPO / "configs").glob("*.eds"))
    return [(f.name, f.read_bytes().decode("utf-8")) for f in files]


def _sections(lines: list[str]) -> list[tuple[int, int]]:
    """(first line, end line) of each [section]."""
    starts = [i for i, ln in enumerate(lines) if ln.lstrip().startswith("[")]
    return [(a, b) for a, b in zip(starts, [*starts[1:], len(lines)], strict=True)]


def mutate(text: str, kind: str, rng: random.Random) -> bytes:
    lines = text.splitlines(keepends=True)
    if kind == "empty":
        return rng.choice([b"", b"\n", b"   \r\n\t\n", b"\n" * 100])
    if kind == "truncate":
        b = text.encode("utf-8")
        return b[:rng.randrange(len(b))]
    if kind == "byte_flip":
        b = bytearray(text.encode("utf-8"))
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] = rng.choice([b[i] ^ (1 << rng.randrange(8)), rng.randrange(256), ord("["), ord("]"), ord("="),
                               ord("\n"), 0])
        return bytes(b)
    if kind == "line_delete":
        for _ in range(rng.randint(1, 5)):
            if lines:
                del lines[rng.randrange(len(lines))]
        return "".join(lines).encode("utf-8")
    secs = _sections(lines)
    if kind == "section_delete":
        a, b = rng.choice(secs)
        del lines[a:b]
        return "".join(lines).encode("utf-8")
    if kind == "dup_section":
        a, b = rng.choice(secs)
        if rng.random() < 0.5 or b - a < 2:
            j = rng.choice([s for s, _ in secs] + [len(lines)])
            lines[j:j] = lines[a:b] if lines[b - 1].endswith("\n") else [*lines[a:b - 1], lines[b - 1] + "\n"]
        else:
            k = rng.randrange(a + 1, b)
            lines.insert(rng.randrange(a + 1, b + 1), lines[k] if lines[k].endswith("\n") else lines[k] + "\n")
        return "".join(lines).encode("utf-8")
    # bad_value / bad_datatype: a key=value line of a random section gets a new value
    keys = ("DataType", "AccessType") if kind == "bad_datatype" else KEYS
    cands = [i for i, ln in enumerate(lines) if re.match(rf"^\s*({'|'.join(keys)})\s*=", ln)]
    if not cands:
        return "".join(lines).encode("utf-8")
    for _ in range(rng.randint(1, 3)):
        i = rng.choice(cands)
        key = lines[i].split("=", 1)[0].strip()
        if key == "DataType":
            value = rng.choice(DATATYPES)
        elif key == "AccessType":
            value = rng.choice(ACCESS)
        else:
            value = rng.choice(GARBAGE + (str(rng.getrandbits(rng.choice((4, 8, 16, 32, 40)))),
                                          f"0x{rng.getrandbits(32):08X}"))
        lines[i] = f"{key}={value}\n"
    return "".join(lines).encode("utf-8")


class _Alarm(Exception):
    pass


def _on_alarm(signum, frame):
    raise _Alarm()


_WHEEL = config.load().wheel
_FMT = config.load().tach_format()


def build(od, bus: can.BusABC) -> None:
    """What the emulated drive and the driver make of an accepted dictionary, without a boot."""
    drive = SimCia402Drive(bus, 5, _WHEEL, eds_path=od)
    drive.node.associate_network(drive.network)      # as start() does, without the boot-up frame
    with drive._lock:
        drive._pdo_dirty = True
        drive._reload_pdo()                          # what NMT start does
        drive._latch_torque(0.01)
        drive._publish()
        for tpdo in drive.node.tpdo.map.values():
            if tpdo.enabled and tpdo.map:
                drive._tpdo_frame(tpdo)
        _ = drive.torque_mode, drive.period_s
    node = canopen.RemoteNode(5, od)
    wheel = CanopenWheel.__new__(CanopenWheel)     # the driver's encoder over that dictionary
    wheel.node = node
    for index in (C.MAX_TORQUE, C.TORQUE_SLOPE, C.CONTROLWORD, C.TARGET_TORQUE, C.MODES_OF_OPERATION):
        if index in node.object_dictionary:
            wheel._encode(index, 1000)
    if C.INTERPOLATION_PERIOD in node.object_dictionary and 1 in node.object_dictionary[C.INTERPOLATION_PERIOD]:
        wheel._encode(C.INTERPOLATION_PERIOD, 10, 1)


def boot(path: Path, od) -> str:
    """Boot the driver against the emulated drive presenting ``od``; 'ok' or 'boot_refused'."""
    ch = f"fuzz-eds-{uuid.uuid4().hex[:10]}"
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    drive = SimCia402Drive(bus, 5, _WHEEL, eds_path=od)
    drive.start()
    wheel = CanopenWheel(can_params({"channel": ch, "node_id": 5, "eds": str(path), "mode": drive.torque_mode,
                                     "rated_torque_nm": 0.5}), _FMT, SimClock(), threaded=False,
                         boot_timeout_s=1.0, lockstep_wait_s=0.2)
    try:
        wheel.start()
        wheel.write_command(WheelCommand(0.0, 0.05, 1))
        for k in range(20):
            wheel.cycle_once(k * 0.01)
        return "ok"
    except DriverError:
        return "boot_refused"
    finally:
        wheel.stop()
        drive.stop()
        bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="mutated files in all")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=10.0, help="s per input before it counts as a hang")
    ap.add_argument("--boot-every", type=int, default=0, help="boot the driver on every n-th accepted input (0: none)")
    ap.add_argument("--keep", type=Path, default=None, help="directory for the first few other/hang files")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.CRITICAL)
    logging.getLogger().handlers = [logging.NullHandler()]
    logging.getLogger().setLevel(logging.CRITICAL)
    canopen.Network.NOTIFIER_CYCLE = 0.01
    signal.signal(signal.SIGALRM, _on_alarm)
    rng = random.Random(args.seed)
    srcs = sources()
    # inputs spread over the sources by the inverse of their size, so the large vendor files (up to
    # 400 kB) do not take most of the run; each source still gets over a thousand at --n 100000
    weights = [1.0 / max(1, len(t)) for _, t in srcs]
    res = {c: {"ok": 0, "refused": 0, "other": 0, "hang": 0} for c in CLASSES}
    booted = {"ok": 0, "boot_refused": 0}
    others: dict[str, int] = {}
    slowest = (0.0, "")
    kept = 0
    accepted = 0
    bus = can.Bus(interface="virtual", channel=f"fuzz-eds-{uuid.uuid4().hex[:10]}", receive_own_messages=False)
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as td:
        p = Path(td) / "m.eds"
        for k in range(args.n):
            name, text = rng.choices(srcs, weights)[0]
            kind = CLASSES[k % len(CLASSES)]
            data = mutate(text, kind, rng)
            p.write_bytes(data)
            t0 = time.perf_counter()
            signal.setitimer(signal.ITIMER_REAL, args.timeout)
            verdict = "ok"
            try:
                od = C.load_eds(p, 5)
                build(od, bus)
                accepted += 1
                if args.boot_every and accepted % args.boot_every == 0:
                    booted[boot(p, od)] += 1
            except _Alarm:
                verdict = "hang"
            except C.EdsError as e:
                verdict = "refused"
                msg = str(e)
                if "\n" in msg or not msg.startswith(f"EDS {p}: "):
                    verdict = "other"
                    others[f"bad message: {msg[:100]!r}"] = others.get(f"bad message: {msg[:100]!r}", 0) + 1
            except Exception as e:  # noqa: BLE001  (what the fuzz looks for)
                verdict = "other"
                key = f"{name} {kind} {type(e).__name__}: {str(e)[:100]}"
                others[key] = others.get(key, 0) + 1
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            dt = time.perf_counter() - t0
            if dt > slowest[0]:
                slowest = (dt, f"{name} {kind}")
            res[kind][verdict] += 1
            if verdict in ("other", "hang") and args.keep and kept < 20:
                args.keep.mkdir(parents=True, exist_ok=True)
                (args.keep / f"{k}-{kind}-{verdict}-{name}").write_bytes(data)
                kept += 1
    bus.shutdown()
    wall = time.perf_counter() - t_all
    bad = 0
    for kind in CLASSES:
        r = res[kind]
        bad += r["other"] + r["hang"]
        print(f"{kind:14s} ok={r['ok']} refused={r['refused']} other={r['other']} hang={r['hang']}")
    total = {v: sum(r[v] for r in res.values()) for v in ("ok", "refused", "other", "hang")}
    print(f"{'all':14s} n={args.n} ok={total['ok']} refused={total['refused']} other={total['other']} "
          f"hang={total['hang']} slowest={slowest[0]:.3f}s ({slowest[1]}) wall={wall:.1f}s")
    if args.boot_every:
        print(f"booted: ok={booted['ok']} refused at boot (DriverError)={booted['boot_refused']}")
    for key, c in sorted(others.items(), key=lambda kv: -kv[1])[:15]:
        print(f"      other x{c}: {key}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
