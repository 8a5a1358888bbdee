"""Fuzz the telemetry-log reader and ``rwdither replay`` with mutated logs and files beside them
(run on demand, not part of the tests).

    python benchmarks/fuzz_logs.py [--n 100000] [--classes meta,body,...] [--timeout 10] [--seed 1]

A short sim log (the ``offset`` case, 2.4 s: 12 records) is written with the project's own writer
(``LogSink``: the log, its event log and a checkpoint every 3 records), then, per input, one class
of mutation is applied and the result is read with ``ground.logs.read_log`` and replayed
in-process with the function ``rwdither replay`` runs (each input read by the bulk reader, one in
four, or the line reader; a log the reader refuses is replayed one time in ten, since the replay
starts with that same read) (``tools.cli.main(["replay", ...])``:
``--diff --json`` with ``--jobs 2`` (always for the checkpoint and sidecar classes, one in three
otherwise, else ``--jobs 1``), sometimes ``--out``, ``--update-reference`` or ``--force``; in a
temporary directory on ``/dev/shm`` where there is one):

- ``meta``: the meta line: deep nesting, wrong types for its keys (``text_columns``, ``config``,
  ``initial_state``, ``attitude``, ``case``, ...), huge numbers, keys removed, truncation;
- ``body``: the records: byte flips, inserted/deleted runs, truncation, a field set to a huge,
  non-integral, non-finite or overlong number;
- ``initial_state``: a hand-over state in the meta with one field (or an item of it) replaced by
  any JSON value (Infinity and NaN included);
- ``checkpoints``: the checkpoint file: states mutated the same way, records odd, lines torn,
  bytes flipped;
- ``events``: the event log: byte flips, fields replaced, lines removed or torn;
- ``sidecar``: a checkpoint file or event log that is a FIFO, a link to ``/dev/zero``, a
  directory, a dangling link or a sparse file larger than ``MAX_SIDECAR_BYTES``.

Each input is classed ``ok`` (read and replayed: exit 0 or 1), ``refused`` (one ``LogError`` from
the reader, or exit 2 with one line on stderr), ``other`` (any other exception, a message of more
than one line, or a read log whose integer column is not int64 in range: a bug), or ``hang``
(still running after ``--timeout`` s, stopped by SIGALRM). Prints per-class counts, the slowest
input's time, and writes the first few ``other``/``hang`` inputs to ``--keep DIR``.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import os
import random
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

from rwdither.fsw import config
from rwdither.fsw.app import record_columns
from rwdither.fsw.telemetry import log as tlog
from rwdither.fsw.telemetry.channels import channel, is_integer_column
from rwdither.fsw.telemetry.checkpoints import CheckpointWriter, checkpoints_path_for
from rwdither.fsw.telemetry.events_log import EventLogWriter, events_path_for
from rwdither.fsw.telemetry.log import LogError, TelemetryLogWriter, make_meta
from rwdither.fsw.telemetry.recorder import LogSink
from rwdither.ground import logs as glogs
from rwdither.ground.logs import read_log
from rwdither.harness import simulation as runner
from rwdither.tools import cli

CLASSES = ("meta", "body", "initial_state", "checkpoints", "events", "sidecar")
HUGE = ["1e300", "-1e300", "1e19", "-1e19", "9223372036854775808", "-9223372036854775809", "18446744073709551616",
        "2.5", "-0.5", "4096", "-2", "1e-300", "nan", "inf", "-inf", "0x10", "1_000", "+3", "3.", ".5", "1e", "--1",
        "9" * 400, "0." + "1" * 400, "", " 1", "1 ", "\"1\"", "١"]


def write_source(d: Path) -> Path:
    """The 12-record sim log with its event log and checkpoints (every 3 records) beside it."""
    cfg = config.load().with_case("offset").with_overrides({"scenario": {"duration_s": 2.4}})
    p = d / "src.log.csv"
    w = TelemetryLogWriter(p, make_meta(cfg, case="offset", kind="sim"), record_columns(3), overwrite=True)
    sink = LogSink(w, 3, EventLogWriter(events_path_for(p), overwrite=True),
                   checkpoint_writer=CheckpointWriter(checkpoints_path_for(p), 3, overwrite=True))
    try:
        runner.run(cfg, sinks=[[sink]])
    finally:
        sink.close()
    return p


# -- values ------------------------------------------------------------------------------------------

def any_json(rng: random.Random, depth: int = 0):
    r = rng.random()
    if r < 0.12:
        return None
    if r < 0.2:
        return rng.choice([True, False])
    if r < 0.4:
        return rng.choice([0, 1, -1, 2, 3, 7, 2 ** 31, 2 ** 63 - 1, 2 ** 63, -2 ** 63, -2 ** 63 - 1, 2 ** 64, 10 ** 30,
                           rng.randint(-10 ** 6, 10 ** 6)])
    if r < 0.58:
        return rng.choice([0.0, -0.0, 0.5, 1.5, 1e300, -1e300, 1e-320, float("inf"), float("-inf"), float("nan"),
                           rng.uniform(-1e6, 1e6)])
    if r < 0.7:
        return rng.choice(["", "x", "1", "0", "nan", "Infinity", "CONTROL", "١", "a" * 300])
    if depth > 3:
        return rng.randint(0, 5)
    if r < 0.85:
        return [any_json(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    keys = ["0", "1", "5", "x", "-1", "", "mode"]
    return {rng.choice(keys): any_json(rng, depth + 1) for _ in range(rng.randint(0, 3))}


def nested(rng: random.Random, inner=1):
    n = rng.choice([10, 500, 990, 1000, 2000, 5000, 100000])
    if rng.random() < 0.5:
        return "[" * n + json.dumps(inner) + "]" * n
    return '{"a":' * n + json.dumps(inner) + "}" * n


def dumps(obj) -> str:
    """JSON as a hand-edited file may hold it (NaN, Infinity allowed)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=True)


def mutate_state(state: dict, rng: random.Random):
    """One field of a snapshot (or an item of it, or the whole) replaced by any JSON value."""
    s = json.loads(json.dumps(state))
    r = rng.random()
    if r < 0.05:
        return any_json(rng)
    key = rng.choice(sorted(s) + ["extra"])
    if r < 0.12:
        s.pop(key, None)
        return s
    v = s.get(key)
    if isinstance(v, list) and v and r < 0.6:
        i = rng.randrange(len(v))
        if isinstance(v[i], list) and v[i] and rng.random() < 0.6:
            v[i][rng.randrange(len(v[i]))] = any_json(rng)
        else:
            v[i] = any_json(rng)
    elif isinstance(v, dict) and r < 0.6:
        v[rng.choice(list(v) + ["x", "-1", "99"])] = any_json(rng)
    else:
        s[key] = any_json(rng)
    return s


def flip(b: bytes, rng: random.Random, n_ops: int | None = None) -> bytes:
    b = bytearray(b)
    for _ in range(n_ops or rng.randint(1, 4)):
        if not b:
            break
        i = rng.randrange(len(b))
        op = rng.random()
        if op < 0.35:
            b[i] ^= 1 << rng.randrange(8)
        elif op < 0.55:
            b[i] = rng.choice(b",\n\r\"#0-.e+ \x00\xff9")
        elif op < 0.75:
            b[i:i] = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 12)))
        elif op < 0.93:
            del b[i:i + rng.randint(1, 40)]
        else:
            del b[i:]
    return bytes(b)


# -- one input ----------------------------------------------------------------------------------------

class Source:
    def __init__(self, path: Path) -> None:
        self.lines = path.read_text().split("\n")
        self.meta = json.loads(self.lines[1][len(tlog.META_PREFIX):])
        self.columns = self.lines[2].split(",")
        self.events = events_path_for(path).read_bytes()
        self.checkpoints = checkpoints_path_for(path).read_text().split("\n")
        self.states = [json.loads(x)["state"] for x in self.checkpoints[1:] if x]


def make_input(src: Source, cls: str, rng: random.Random, d: Path) -> tuple[Path, list[str]]:
    """Write one mutated log (and its sidecars) into ``d``; -> (log path, extra replay arguments)."""
    for q in d.iterdir():
        if q.is_dir() and not q.is_symlink():
            shutil.rmtree(q)
        else:
            q.unlink()
    p = d / "m.log.csv"
    lines = list(src.lines)
    meta = json.loads(json.dumps(src.meta))
    ev, cp = src.events, "\n".join(src.checkpoints).encode()
    sidecar_kind = None
    if cls == "meta":
        r = rng.random()
        if r < 0.2:
            lines[1] = tlog.META_PREFIX + nested(rng, meta)
        else:
            key = rng.choice(["text_columns", "config", "config_hash", "case", "attitude", "initial_state",
                              "code_version", "kind", "source", "x"])
            if r < 0.3:
                meta.pop(key, None)
            elif key == "config" and r < 0.6:
                sec = rng.choice(list(meta["config"]) + ["tach", "x"])
                if rng.random() < 0.5 and isinstance(meta["config"].get(sec), dict) and meta["config"][sec]:
                    meta["config"][sec][rng.choice(list(meta["config"][sec]))] = any_json(rng)
                else:
                    meta["config"][sec] = any_json(rng)
            elif key == "text_columns":
                meta[key] = rng.choice([any_json(rng), [rng.choice(src.columns)], [[src.columns[0]]],
                                        [rng.choice(src.columns), "no_such"], src.columns[:3]])
            elif key == "initial_state" and r < 0.7:
                meta[key] = mutate_state(src.states[0], rng)
            elif r < 0.75:
                meta[key] = "__nested__"          # deep nesting inside one key
            else:
                meta[key] = any_json(rng)
            lines[1] = tlog.META_PREFIX + dumps(meta).replace('"__nested__"', nested(rng), 1)
            if rng.random() < 0.1:
                lines[1] = lines[1][:rng.randrange(len(lines[1]))]
    elif cls == "body":
        if rng.random() < 0.5:
            k = rng.randrange(3, len(lines) - 1)
            row = lines[k].split(",")
            j = rng.randrange(len(row))
            if rng.random() < 0.7:
                j = rng.choice([i for i, c in enumerate(src.columns) if is_integer_column(c)])
            if j < len(row):
                row[j] = rng.choice(HUGE)
            lines[k] = ",".join(row)
        else:
            body = "\n".join(lines[3:]).encode()
            lines = lines[:3] + flip(body, rng).decode("utf-8", "replace").split("\n")
    elif cls == "initial_state":
        meta["initial_state"] = mutate_state(src.states[rng.randrange(len(src.states))], rng)
        lines[1] = tlog.META_PREFIX + dumps(meta)
    elif cls == "checkpoints":
        cps = list(src.checkpoints)
        r = rng.random()
        if r < 0.45:
            k = rng.randrange(1, len(cps) - 1)
            obj = json.loads(cps[k])
            obj["state"] = mutate_state(obj["state"], rng)
            cps[k] = dumps(obj)
        elif r < 0.6:
            k = rng.randrange(1, len(cps) - 1)
            obj = json.loads(cps[k])
            obj["record"] = rng.choice([0, 1, 2, 11, 12, 13, -1, 10 ** 30, 1.5, "5", None])
            cps[k] = dumps(obj)
        elif r < 0.7:
            cps.insert(rng.randrange(1, len(cps)), dumps({"record": rng.randint(1, 11), "state": any_json(rng)}))
        elif r < 0.78:
            cps.insert(rng.randrange(1, len(cps)), '{"record": 7, "state": ' + nested(rng) + "}")
        cp = "\n".join(cps).encode()
        if r >= 0.78:
            cp = flip(cp, rng)
    elif cls == "events":
        if rng.random() < 0.5:
            ev = flip(ev, rng)
        else:
            ls = ev.decode().split("\n")
            if len(ls) > 3:
                k = rng.randrange(2, len(ls) - 1)
                f = ls[k].split(",")
                f[rng.randrange(len(f))] = rng.choice(HUGE)
                ls[k] = ",".join(f)
            ev = "\n".join(ls).encode()
    elif cls == "sidecar":
        sidecar_kind = rng.choice(["fifo", "dev_zero", "directory", "dangling", "sparse", "dev_null"])
    else:
        raise ValueError(cls)
    p.write_text("\n".join(lines))
    which = rng.choice([checkpoints_path_for(p), events_path_for(p)])
    for q, data in ((checkpoints_path_for(p), cp), (events_path_for(p), ev)):
        if sidecar_kind is not None and q == which:
            if sidecar_kind == "fifo":
                os.mkfifo(q)
            elif sidecar_kind == "dev_zero":
                q.symlink_to("/dev/zero")
            elif sidecar_kind == "dev_null":
                q.symlink_to("/dev/null")
            elif sidecar_kind == "directory":
                q.mkdir()
            elif sidecar_kind == "dangling":
                q.symlink_to(d / "nowhere")
            else:
                with open(q, "wb") as f:
                    f.write(data)
                    f.truncate(tlog.MAX_SIDECAR_BYTES + 1 + rng.randrange(1 << 20))   # sparse: no disk used
        else:
            q.write_bytes(data)
    # pieces in a forked process where the checkpoints or the sidecars are what is mutated, else one in three
    jobs = "2" if cls in ("checkpoints", "sidecar") or rng.random() < 0.33 else "1"
    argv = ["--diff", "--json", "--jobs", jobs]
    r = rng.random()
    if r < 0.1:
        argv = ["--json", "--out", str(d / "out")]
    elif r < 0.15:
        argv = ["--update-reference", "--json"]
    elif r < 0.25:
        argv += ["--force"]
    return p, argv


def check_read(p: Path) -> str:
    """``read_log`` alone: ``ok`` / ``refused``; a read log whose integer column is not int64 in
    range raises AssertionError (a silent wrap: ``other``)."""
    try:
        d = read_log(p)
    except LogError as e:
        if "\n" in str(e):
            raise AssertionError(f"LogError of several lines: {str(e)[:80]!r}") from None
        return "refused"
    text = set(d.meta.get("text_columns", []))
    for c, a in d.data.items():
        if c in text or not is_integer_column(c):
            continue
        if a.dtype.kind != "i":
            raise AssertionError(f"integer column {c} read as {a.dtype}")
        lo, hi = glogs.INT64_MIN, glogs.INT64_MAX
        tach = glogs._tach_counts_range(d.meta)
        if channel(c).name == "tach_counts" and tach is not None:
            lo, hi = tach[:2]
        if a.size and not (a.min() >= lo and a.max() <= hi):
            raise AssertionError(f"{c}: values outside {lo}..{hi}")
    return "ok"


def run_replay(p: Path, argv: list[str]) -> str:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(["replay", str(p), *argv])
    e = err.getvalue()
    if rc in (0, 1):
        return "ok"
    if rc == 2:
        # one error line, after any warnings (a torn log replayed with --force says so first)
        lines = e.splitlines()
        errors = [ln for ln in lines if not ln.startswith("rwdither replay: warning: ")]
        if len(errors) != 1 or not errors[0].startswith("rwdither replay: ") or not e.endswith("\n") \
                or any(not ln.startswith("rwdither replay: ") for ln in lines):
            raise AssertionError(f"exit 2 with {len(lines)} lines on stderr: {e[:120]!r}")
        return "refused"
    raise AssertionError(f"exit {rc}: {e[:120]!r}")


class _Alarm(BaseException):
    pass


def _on_alarm(signum, frame):
    raise _Alarm()


class _Count(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.n = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.n += 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="mutated inputs in all (spread over the classes)")
    ap.add_argument("--classes", default=",".join(CLASSES))
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds per input before it counts as a hang")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", type=Path, default=None, help="directory for the first few other/hang inputs")
    args = ap.parse_args(argv)
    classes = args.classes.split(",")
    for c in classes:
        if c not in CLASSES:
            ap.error(f"--classes: unknown class {c!r} (known: {', '.join(CLASSES)})")
    counter = _Count()
    logging.getLogger().handlers = [counter]          # count records, print none
    logging.getLogger().setLevel(logging.WARNING)
    signal.signal(signal.SIGALRM, _on_alarm)
    rng = random.Random(args.seed)
    res = {c: {"ok": 0, "refused": 0, "other": 0, "hang": 0} for c in classes}
    reads = {c: {"ok": 0, "refused": 0} for c in classes}
    others: dict[str, int] = {}
    slowest = (0.0, "")
    kept = 0
    t_all = time.perf_counter()
    shm = Path("/dev/shm")             # a RAM file system where there is one: the replay's fsyncs cost nothing
    with tempfile.TemporaryDirectory(dir=shm if shm.is_dir() and os.access(shm, os.W_OK) else None) as td:
        td = Path(td)
        (td / "src").mkdir()
        src = Source(write_source(td / "src"))
        work = td / "w"
        work.mkdir()
        for k in range(args.n):
            cls = classes[k % len(classes)]
            p, extra = make_input(src, cls, rng, work)
            glogs._BULK = rng.random() < 0.25         # the bulk reader (pyarrow: slow on tiny files) or the line reader
            kind = "ok"
            why = ""
            t0 = time.perf_counter()
            signal.setitimer(signal.ITIMER_REAL, args.timeout)
            try:
                kind = check_read(p)
                reads[cls][kind] += 1
                if kind == "ok" or cls in ("initial_state", "checkpoints", "events", "sidecar") \
                        or rng.random() < 0.1:
                    kind = run_replay(p, extra)   # a log the reader refuses the replay refuses: sampled
            except _Alarm:
                kind = "hang"
            except BaseException as e:  # noqa: BLE001  (what the fuzz looks for)
                if isinstance(e, KeyboardInterrupt):
                    raise
                kind = "other"
                why = "".join(traceback.format_exception(e))
                key = f"{cls}: {type(e).__name__}: {str(e)[:100]}"
                others[key] = others.get(key, 0) + 1
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            dt = time.perf_counter() - t0
            if dt > slowest[0]:
                slowest = (dt, cls)
            res[cls][kind] += 1
            if kind in ("other", "hang") and args.keep and kept < 20:
                dst = args.keep / f"{cls}-{kind}-{k}"
                dst.mkdir(parents=True, exist_ok=True)
                for q in work.iterdir():
                    if q.is_file() and not q.is_symlink() and q.stat().st_size < 1 << 22:
                        shutil.copy(q, dst / q.name)
                (dst / "argv.txt").write_text(" ".join(extra) + "\n")
                (dst / "why.txt").write_text(f"bulk reader: {glogs._BULK}\n"
                                             + (why or f"{kind} after {args.timeout} s\n"))
                kept += 1
    wall = time.perf_counter() - t_all
    bad = 0
    for c in classes:
        r = res[c]
        bad += r["other"] + r["hang"]
        print(f"{c:14s} n={sum(r.values())} ok={r['ok']} refused={r['refused']} other={r['other']} "
              f"hang={r['hang']} (reader alone: ok={reads[c]['ok']} refused={reads[c]['refused']})")
    print(f"total n={args.n} escapes={sum(r['other'] for r in res.values())} "
          f"hangs={sum(r['hang'] for r in res.values())} slowest={slowest[0]:.3f}s ({slowest[1]}) "
          f"log_records={counter.n} wall={wall:.1f}s")
    for key, c in sorted(others.items(), key=lambda kv: -kv[1])[:15]:
        print(f"      other x{c}: {key}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
