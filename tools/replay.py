"""``rwdither replay LOG``: logged inputs through a fresh flight code, deterministically (REQ RPL-001..007).

What LOG is decides what happens (the first line is sniffed, then the suffix):

- a telemetry log (``# rwdither-log v1``, as ``rwdither sim`` writes): its config is rebuilt from the
  meta (``fsw.config.from_mapping(meta["config"])``; a sim log's meta holds the case config already
  merged), a fresh ``FlightSoftware`` is fed the logged inputs through ``drivers.replay.ReplayBackend``
  and the recomputed records are kept; ``--diff`` compares them with the logged ones over
  ``fsw.app.output_columns(n)``, bit for bit; ``--config``/``--set`` with a config that differs from
  the log's is a what-if replay (diff, table + plot); ``--update-reference`` rewrites LOG with the
  recomputed records;
- a raw CAN log (``.blf``, ``.asc``, candump ``.log``, ``.trc``, ``.mf4``): its frames are sent, in
  order and stamped with their logged times, onto a python-can ``virtual`` bus (``--channel``)
  where a ``ListenOnlyCanWheel`` decodes them; its tach samples go to a one-wheel flight
  code at the control rate on the logged timeline; a summary of the frames and of the commands;
- any other file: a plain tach CSV (``fsw.telemetry.log.TACH_CSV_DOC``): one wheel's compensation
  without attitude control, ``request_nm`` from an optional column, commands written to a log in --out.

Exit status: 0 done (a what-if replay included); 1 ``--diff`` found differences with the log's own
config (a regression); 2 bad input (unreadable, truncated, corrupt, reordered or mismatched log,
NaN, a meta config that does not hash to the meta's ``config_hash``, each without ``--force`` where
it applies), with one message on stderr naming the file and the line or record.
"""
from __future__ import annotations

import copy
import itertools
import json
import os
import re
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rwdither.fsw import config as cfgmod
from rwdither.fsw.errors import ExitCode, RwditherError
from rwdither.fsw.telemetry.channels import wheel_column as W

MAX_PRINTED = 20
REPLAY_SUFFIX = ".replay.log.csv"


def register(sub) -> None:
    p = sub.add_parser("replay", help="replay a telemetry, CAN or tach log through the flight code",
                       description="Feed the inputs recorded in LOG to a fresh flight software instance, "
                                   "cycle by cycle on a simulated clock, and compare what it computes with "
                                   "what was logged (bit for bit). Also: what-if replays with another config, "
                                   "raw CAN logs onto a virtual bus, plain tach CSV files through one wheel's "
                                   "compensation.")
    p.add_argument("log", metavar="LOG", help="telemetry log (.log.csv), raw CAN log (.blf/.asc/.log) or tach CSV")
    p.add_argument("--diff", action="store_true", help="compare recomputed outputs with the logged ones")
    p.add_argument("--config", metavar="OTHER.yaml",
                   help="replay with this config instead of the log's (a what-if replay if it differs)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable)")
    p.add_argument("--force", action="store_true",
                   help="replay although the log is truncated or its meta config does not hash to its "
                        "config_hash (edited or corrupt meta)")
    p.add_argument("--realtime", action="store_true", help="pace the cycles at the logged times")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="telemetry log with checkpoints: replay it in up to N pieces at once, one process "
                        "each (default: the usable cores; 1: one piece)")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.add_argument("--out", help="output directory (replayed log, what-if plot; default rwdither-out for "
                                 "what-if and tach CSV runs, nothing written otherwise)")
    p.add_argument("--update-reference", action="store_true",
                   help="rewrite LOG with the recomputed records (after an intended change of the flight code)")
    p.add_argument("--channel", default=None,
                   help="virtual CAN channel for a raw CAN log (default: a new unique one)")
    p.add_argument("--other-node", type=int, action="append", default=[], metavar="N",
                   help="raw CAN log: CANopen node N (1-127) is another device on the bus, e.g. a CiA 404 "
                        "torque sensor; its frames are counted, not taken as the drive's unexpected frames")
    p.set_defaults(func=main)


class ReplayInputError(RwditherError):
    """Bad input: printed as one message, exit 2."""

    exit_code = ExitCode.BAD_INPUT


# ----------------------------------------------------------------------------------------------
# the replay itself (also used by the benchmark)
# ----------------------------------------------------------------------------------------------

class ReplayRun:
    """A replay's recomputed records (as rows of ``record_columns``), its backend and its events."""

    def __init__(self, sink, backend, wall_s: float) -> None:
        self.sink = sink
        self.backend = backend
        self.wall_s = wall_s
        self.events = sink.events                  # event tuples, as emitted
        self.cycle_events = sink.cycle_events      # (cycle, event) pairs
        self.counters = backend.counters
        self.pieces: list = []
        self._records: list | None = None

    @property
    def n_cycles(self) -> int:
        """Cycles replayed (no record is built to count them)."""
        return len(self.sink.cycles)

    @property
    def rows(self) -> list[tuple]:
        return self.sink.rows

    @property
    def records(self) -> list[dict]:
        """One dict per cycle (built on first use)."""
        if self._records is None:
            self._records = self.sink.records()
        return self._records

    def columns(self, names) -> dict:
        """``{column: numpy array}`` of the recomputed values."""
        return {c: np.asarray(v) for c, v in self.sink.column_lists(list(names)).items()}


def log_kind(path: str | os.PathLike) -> str:
    """``"telemetry"``, ``"can"`` or ``"tach_csv"`` for a file (sniffs the first line, then the suffix)."""
    from rwdither.fsw.telemetry.log import MAGIC_PREFIX
    from rwdither.ground.can_logs import CAN_SUFFIXES

    p = Path(path)
    try:
        with open(p, "rb") as f:
            head = f.read(len(MAGIC_PREFIX))
    except OSError as e:
        raise ReplayInputError(f"{p}: cannot read: {e}") from e
    # An empty file, a garbled magic line or the telemetry log's own name: read as a telemetry
    # log, so the reader's message (naming the line) is the one the user sees.
    if not head or head.startswith(b"# rwdither") or p.name.endswith(".log.csv"):
        return "telemetry"
    if p.suffix.lower() in CAN_SUFFIXES:
        return "can"
    return "tach_csv"


def _replay_setup(log_data, cfg, n_wheels, attitude, initial_state):
    """The backend, the flight code (restored to the log's hand-over state) and the wheel count."""
    from rwdither.backends.replay import ReplayBackend, wheel_count
    from rwdither.fsw.app import FlightSoftware, FlightTables
    from rwdither.ground.logs import ReplayError

    n = n_wheels if n_wheels is not None else wheel_count(log_data)
    if attitude is None:
        attitude = log_data.meta.get("attitude", True) is not False
    be = ReplayBackend(log_data, n, request_inputs=not attitude, torque_limit_nm=cfg.controller.torque_limit_nm)
    tables = FlightTables.from_config(cfg, attitude=attitude)
    fsw = FlightSoftware(tables, n)
    state = initial_state if initial_state is not None else log_data.meta.get("initial_state")
    if state is not None:
        try:
            fsw.restore(state)
        except ValueError as e:
            raise ReplayError(f"{log_data.path}:2: meta initial_state: {e}") from None
    return be, fsw, tables, n


def _fly(fsw, be, cfg, sinks: list) -> None:
    """The one loop over the backend's records (from its cursor to its ``end``)."""
    from rwdither.fsw.clock import SimClock
    from rwdither.fsw.loop import FlightLoop, paused_gc

    t_first = be.times_s[be.k + 1]
    loop = FlightLoop(fsw, be, SimClock(t_first), cfg.controller.rate_hz, t0_s=t_first, sinks=sinks)
    with paused_gc():
        loop.run(be.end - be.k - 1)


def replay_log(log_data, cfg, *, n_wheels: int | None = None, realtime: bool = False,
               attitude: bool | None = None, initial_state: dict | None = None,
               sinks: tuple = ()) -> ReplayRun:
    """Run a fresh ``FlightSoftware`` built from ``cfg`` over a telemetry log's inputs (REQ RPL-002).

    ``attitude`` None: from the meta (``"attitude": false`` = a torque-profile log whose logged
    ``request_nm_i`` are inputs). ``initial_state`` (default: the meta's ``"initial_state"``, which a
    warm-started or hardware-in-the-loop phase logs) is the flight code's state at hand-over: the
    fresh flight code restores it first, so the replay starts where the logged flight code started.
    ``realtime`` paces cycle k at ``t_k - t_0`` seconds after the start; otherwise cycles run back to
    back. The one loop (``fsw.loop.FlightLoop``) flies it; the records are kept as rows. ``sinks``
    see every cycle too (e.g. a ``CheckpointSink``).
    """
    from rwdither.fsw.clock import MonotonicClock
    from rwdither.fsw.telemetry.recorder import CycleSink

    be, fsw, _, n = _replay_setup(log_data, cfg, n_wheels, attitude, initial_state)
    if realtime:
        be.wall = MonotonicClock()
    sink = CycleSink(n)
    t0 = time.perf_counter()
    _fly(fsw, be, cfg, [sink, *sinks])
    return ReplayRun(sink, be, time.perf_counter() - t0)


class CheckpointSink:
    """Collects a checkpoint every ``every`` cycles it sees (``fsw.telemetry.checkpoints``), to be
    written beside a log made from a replay (``write``)."""

    def __init__(self, every: int) -> None:
        from rwdither.fsw.telemetry.checkpoints import CHECKPOINT_EVERY_CYCLES
        self.every = int(every) if every else CHECKPOINT_EVERY_CYCLES
        if self.every < 1:
            raise ValueError(f"checkpoint interval must be >= 1 record, got {every}")
        self.records = 0
        self.points: list[tuple[int, float, dict]] = []

    def on_cycle(self, fsw, inp, out) -> None:
        self.records += 1
        if self.records % self.every == 0:
            self.points.append((self.records, inp.t_s, fsw.snapshot()))

    def write(self, path: str | os.PathLike) -> Path:
        """The checkpoints file at ``path``, atomically (a temporary file beside it, then renamed)."""
        from rwdither.fsw.telemetry.checkpoints import CheckpointWriter
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        w = CheckpointWriter(tmp, self.every, overwrite=True)
        try:
            for r, t_s, state in self.points:
                w.write(r, t_s, state)
        finally:
            w.close()
        os.replace(tmp, p)
        return p


def write_events(path: str | os.PathLike, cycle_events: list) -> Path:
    """An event log (``fsw.telemetry.events_log``) of ``(cycle, event)`` pairs, atomically."""
    from rwdither.fsw.telemetry.events_log import EventLogWriter
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    w = EventLogWriter(tmp, overwrite=True)
    try:
        for c, group in itertools.groupby(cycle_events, key=lambda ce: ce[0]):
            w.write_events(c, [e for _, e in group])
    finally:
        w.close()
    os.replace(tmp, p)
    return p


# ----------------------------------------------------------------------------------------------
# a replay in pieces, from the log's checkpoints, on several cores
# ----------------------------------------------------------------------------------------------

@dataclass
class Piece:
    """Records ``first .. end - 1``, started from the checkpoint at ``first`` (piece 0: the log's start).

    ``where``: ``"here"`` (this process) or ``"child"`` (a forked process); ``verified``: the piece
    before it ended in exactly the checkpointed state (piece 0: True); ``rerun``: replayed again
    here from the verified state because it was not (or its process failed: ``why``); ``done_s``:
    seconds from the replay's start until its result was in."""

    first: int
    end: int
    where: str = "here"
    verified: bool = True
    rerun: bool = False
    why: str = ""
    done_s: float = 0.0

    def as_dict(self) -> dict:
        return {"first": self.first, "end": self.end, "where": self.where, "verified": self.verified,
                "rerun": self.rerun, "why": self.why, "done_s": round(self.done_s, 3)}


class OutputRun:
    """A replay's recomputed outputs (``output_columns`` order), its events and counters."""

    def __init__(self, outputs: np.ndarray, n_wheels: int, cycle_events: list, counters: dict,
                 wall_s: float, pieces: list[Piece]) -> None:
        from rwdither.fsw.telemetry.channels import output_columns
        self.outputs = outputs
        self.n = n_wheels
        self.cycle_events = cycle_events
        self.counters = counters
        self.wall_s = wall_s
        self.pieces = pieces
        self._index = {c: j for j, c in enumerate(output_columns(n_wheels))}

    @property
    def n_cycles(self) -> int:
        return int(self.outputs.shape[0])

    def columns(self, names) -> dict:
        """``{column: array}`` (int64 for the integer channels, float64 otherwise)."""
        from rwdither.fsw.telemetry.channels import is_integer_column
        out = {}
        for c in names:
            a = self.outputs[:, self._index[c]]
            out[c] = a.astype(np.int64) if is_integer_column(c) else np.ascontiguousarray(a)
        return out


def _same_state(a: dict, b: dict) -> bool:
    """Two snapshots equal as logged (JSON: exact floats, -0.0 and NaN included)."""
    try:
        return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    except (TypeError, ValueError, RecursionError):      # a checkpoint nested too deeply: not the state
        return False


def piece_bounds(n_records: int, checkpoint_records, jobs: int) -> list[int]:
    """The first records of up to ``jobs`` pieces of about equal length: 0, then the checkpoint
    nearest each ideal split (each used once, strictly inside the log)."""
    cps = sorted(r for r in set(checkpoint_records) if 0 < r < n_records)
    firsts = [0]
    if jobs < 2 or not cps:
        return firsts
    arr = np.asarray(cps)
    for j in range(1, jobs):
        ideal = n_records * j / jobs
        r = int(arr[int(np.argmin(np.abs(arr - ideal)))])
        if r > firsts[-1]:
            firsts.append(r)
    return firsts


def _run_piece(fsw, be, cfg, n: int, first: int, end: int, outputs: np.ndarray) -> tuple[dict, list, dict]:
    """Fly records ``first .. end - 1`` into ``outputs[first:end]``; -> final state, events, counters."""
    from rwdither.fsw.telemetry.recorder import OutputSink

    be.seek(first, end)
    sink = OutputSink(n)
    _fly(fsw, be, cfg, [sink])
    if len(sink.rows) != end - first:
        raise RuntimeError(f"piece {first}..{end - 1}: {len(sink.rows)} cycles flown")
    outputs[first:end] = sink.array()
    return fsw.snapshot(), sink.cycle_events, dict(be.counters)


def _fork_piece(fsw_factory, be, cfg, n, first, end, state, outputs):
    """A forked process that flies one piece from ``state``; -> (pid, read end of its result pipe)."""
    import pickle
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                    # the child: fly, report, leave without cleanup
        try:
            os.close(r)
            try:
                fsw = fsw_factory()
                fsw.restore(state)
                res: dict = {"result": _run_piece(fsw, be, cfg, n, first, end, outputs)}
            except BaseException as e:              # noqa: BLE001 (reported to the parent, which reruns)
                res = {"error": f"{type(e).__name__}: {e}"}
            data = pickle.dumps(res, protocol=pickle.HIGHEST_PROTOCOL)
            view = memoryview(data)
            while view:
                view = view[os.write(w, view):]
            os.close(w)
        finally:
            os._exit(0)
    os.close(w)
    return pid, r


def _collect(pid: int, fd: int, deadline: float):
    """The result a piece's process sent, or ``(None, why)`` (failed, or past ``deadline``)."""
    import pickle
    import select
    chunks = []
    why = ""
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                why = "timed out"
                break
            b = os.read(fd, 1 << 20)
            if not b:
                break
            chunks.append(b)
    except BaseException:
        why = "stopped"                 # Ctrl-C or a stop signal while waiting: killed, not waited for
        raise
    finally:
        os.close(fd)
        if why:
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        os.waitpid(pid, 0)
    if why:
        return None, why
    try:
        res = pickle.loads(b"".join(chunks))
    except Exception as e:                          # noqa: BLE001 (a killed child's torn result)
        return None, f"unreadable result ({type(e).__name__})"
    if "error" in res:
        return None, res["error"]
    return res["result"], ""


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def replay_outputs(log_data, cfg, *, n_wheels: int | None = None, attitude: bool | None = None,
                   initial_state: dict | None = None, checkpoints: Mapping[int, dict] | None = None,
                   jobs: int = 1, piece_timeout_s: float | None = None) -> OutputRun:
    """``replay_log`` keeping only the outputs and events, in up to ``jobs`` pieces run at once.

    ``checkpoints`` (``{record: state}``, from ``fsw.telemetry.checkpoints.read_checkpoints``) say
    where a piece may start. Piece 0 runs here from the log's start; each other piece in a forked
    process (Linux), from its checkpoint. A piece counts only when the piece before it ended in
    exactly its checkpointed state: then the pieces together are, bit for bit, the replay from the
    start. Where that fails (a stale, edited or corrupt checkpoint; a changed flight code whose
    state drifts; a failed or hung process, past ``piece_timeout_s``, default 3x this process's own
    piece + 60 s), everything from that piece on is replayed here from the verified state. Without
    checkpoints, with ``jobs`` 1 or off Linux, it is one piece.
    """
    be, fsw, tables, n = _replay_setup(log_data, cfg, n_wheels, attitude, initial_state)
    from rwdither.fsw.app import FlightSoftware
    from rwdither.fsw.telemetry.channels import output_columns

    n_rec = be.n_cycles
    cps = dict(checkpoints or {})
    firsts = piece_bounds(n_rec, cps, jobs if sys.platform.startswith("linux") else 1)
    bounds = list(zip(firsts, firsts[1:] + [n_rec], strict=False))
    n_out = len(output_columns(n))
    t0 = time.perf_counter()
    if len(bounds) > 1:
        import mmap
        buf = mmap.mmap(-1, max(1, n_rec * n_out * 8))          # anonymous, shared with the children
        outputs = np.frombuffer(buf, dtype=np.float64, count=n_rec * n_out).reshape(n_rec, n_out)
    else:
        outputs = np.empty((n_rec, n_out))
    factory = lambda: FlightSoftware(tables, n)                 # noqa: E731
    procs = {j: _fork_piece(factory, be, cfg, n, a, b, cps[a], outputs) for j, (a, b) in enumerate(bounds) if j}
    try:
        pieces = [Piece(a, b, "child" if j else "here") for j, (a, b) in enumerate(bounds)]
        state, events, counters = _run_piece(fsw, be, cfg, n, *bounds[0], outputs)
        pieces[0].done_s = time.perf_counter() - t0
        total = dict(counters)
        deadline = time.monotonic() + (piece_timeout_s if piece_timeout_s is not None
                                       else 3 * pieces[0].done_s + 60.0)
        for j in range(1, len(bounds)):
            pc = pieces[j]
            res, why = _collect(*procs.pop(j), deadline)
            pc.done_s = time.perf_counter() - t0
            pc.verified = _same_state(state, cps[pc.first])
            if not pc.verified:
                res, why = None, "the piece before it did not end in the checkpointed state"
            if res is None:                          # from here on, one piece replayed here
                for pid, fd in procs.values():
                    _collect(pid, fd, 0.0)           # stopped
                procs.clear()
                fsw = factory()
                fsw.restore(state)
                res = _run_piece(fsw, be, cfg, n, pc.first, n_rec, outputs)
                pc.rerun, pc.why, pc.end, pc.where = True, why, n_rec, "here"
                pc.done_s = time.perf_counter() - t0
                del pieces[j + 1:]
            state, evs, cnt = res
            events += evs
            for k, v in cnt.items():
                total[k] = total.get(k, 0) + v
            if pc.rerun:
                break
    finally:
        for pid, fd in procs.values():              # only after an exception here (Ctrl-C)
            _collect(pid, fd, 0.0)
    return OutputRun(outputs, n, events, total, time.perf_counter() - t0, pieces)


@dataclass
class Diff:
    cycles: int
    fields: list
    differences: int
    per_field: dict
    first: list
    cycles_with_differences: int
    diff_cycles: np.ndarray          # sorted cycle indices with at least one difference


def _as_bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _diff(log_data, replayed: Mapping, fields: list[str], max_first: int, value) -> Diff:
    """The comparison behind ``diff_columns`` and ``diff_records``; ``value(field, k)`` is the
    replayed value shown in ``first``."""
    fields = list(fields)
    data = log_data.data
    lens = {f: len(replayed[f]) for f in fields}
    n = next(iter(lens.values()), 0)
    for f in fields:
        if lens[f] != n or len(data[f]) != n:
            raise ValueError(f"diff: field {f!r}: {len(data[f])} logged and {lens[f]} replayed values "
                             f"(expected {n})")
    if not fields:
        return Diff(0, [], 0, {}, [], 0, np.zeros(0, dtype=np.intp))
    mask = np.empty((len(fields), n), dtype=bool)        # mask[j, k]: field j differs in cycle k
    for j, f in enumerate(fields):
        np.not_equal(_as_bits(data[f]), _as_bits(replayed[f]), out=mask[j])
    counts = np.count_nonzero(mask, axis=1)
    per_field = {f: int(c) for f, c in zip(fields, counts, strict=False) if c}
    cyc = np.flatnonzero(mask.any(axis=0))
    first: list[dict] = []
    if max_first > 0 and cyc.size:
        head = cyc[:max_first]                  # each holds at least one difference
        kk, jj = np.nonzero(mask[:, head].T)    # (cycle, field) order
        cycle_col = data["cycle"] if "cycle" in data else None
        for a, j in zip(kk[:max_first].tolist(), jj[:max_first].tolist(), strict=False):
            k, f = int(head[a]), fields[j]
            first.append({"cycle": int(cycle_col[k]) if cycle_col is not None else k, "record": k,
                          "field": f, "logged": data[f][k].item(), "replayed": value(f, k)})
    return Diff(n, fields, int(counts.sum()), per_field, first, int(cyc.size), cyc)


_FAULT_NAME = (re.compile(r"drive fault .*; SAFE$"), re.compile(r"\(wheel (\d+): .*\)$"))


def _event_key(e: tuple) -> tuple:
    """An event row as compared. The record keeps whether a drive fault was reported, not the
    backend's name for it (a replay serves it as ``1``), so the fault's name is left out of the text
    of DRIVE_FAULT and of the MODE_CHANGE it causes; everything else is compared as logged."""
    cycle, t_s, eid, name, sev, text = e
    if name == "DRIVE_FAULT":
        text = _FAULT_NAME[0].sub("drive fault *; SAFE", text)
    elif name == "MODE_CHANGE":
        text = _FAULT_NAME[1].sub(r"(wheel \1: *)", text)
    return (cycle, _as_bits(np.array([t_s]))[0], eid, name, sev, text)


def diff_events(logged: list[tuple], replayed: list[tuple]) -> dict:
    """Compare an event log with the recomputed events, row by row (cycle, time bit for bit, id,
    name, severity, text: ``_event_key``). -> counts and the first difference."""
    first = None
    diffs = 0
    for k in range(max(len(logged), len(replayed))):
        a = logged[k] if k < len(logged) else None
        b = replayed[k] if k < len(replayed) else None
        same = a is not None and b is not None and _event_key(a) == _event_key(b)
        if not same:
            diffs += 1
            if first is None:
                first = {"index": k, "logged": list(a) if a else None, "replayed": list(b) if b else None}
    return {"differences": diffs, "logged": len(logged), "replayed": len(replayed), "first": first}


def diff_columns(log_data, replayed: Mapping[str, np.ndarray], fields, max_first: int = MAX_PRINTED) -> Diff:
    """Field-by-field, bit-for-bit comparison of logged and recomputed columns (REQ RPL-004).

    ``replayed[field]`` is an array (or sequence) of one value per cycle, as long as the log.
    Values are compared as IEEE-754 float64 bit patterns (integers are exact in float64), so
    ``0.0`` and ``-0.0`` differ, NaNs compare by their bit patterns, and nothing is compared with
    a tolerance. ``first`` lists the first ``max_first`` differences in (cycle, field) order as
    ``{cycle, record, field, logged, replayed}``. Columns of unequal length raise ``ValueError``.
    """
    def value(f: str, k: int):
        v = replayed[f][k]
        return v.item() if isinstance(v, np.generic) else v
    return _diff(log_data, replayed, list(fields), max_first, value)


def diff_records(log_data, records: list, fields: list[str], max_first: int = MAX_PRINTED) -> Diff:
    """``diff_columns`` over recomputed records (one dict per cycle); ``first`` shows each
    replayed value as the record holds it."""
    fields = list(fields)
    cols = {f: np.array([r[f] for r in records], dtype=np.float64) for f in fields}
    d = _diff(log_data, cols, fields, max_first, lambda f, k: records[k][f])
    d.cycles = len(records)
    return d


def _replayed_column(replayed, name: str) -> np.ndarray:
    """One field of the replayed outputs as float64: from a mapping of columns or a list of records."""
    if isinstance(replayed, Mapping):
        return np.asarray(replayed[name], dtype=np.float64)
    return np.array([r[name] for r in replayed], dtype=np.float64)


def whatif_table(log_data, replayed, n_wheels: int) -> list[dict]:
    """Per wheel: rms / max of the cmd_torque difference (replayed - logged) and on-times (s).

    ``replayed``: the recomputed outputs, as a mapping of columns or a list of records (one dict
    per cycle). Offset on-time: cycles with a nonzero ``offset_nm_i``; dither on-time: cycles with
    the electronics dither enabled or a nonzero flight-software dither term; each times the median
    logged cycle period.
    """
    t = log_data.data["t_s"].astype(np.float64)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    rows = []
    for i in range(n_wheels):
        col = lambda name, i=i: _replayed_column(replayed, W(name, i))  # noqa: E731
        lg = lambda name, i=i: log_data.data[W(name, i)].astype(np.float64)  # noqa: E731
        cmd_r, cmd_l = col("cmd_torque_nm"), lg("cmd_torque_nm")
        d = cmd_r - cmd_l
        dith_l = (lg("dither_enabled") != 0) | (lg("dither_fsw_nm") != 0)
        dith_r = (col("dither_enabled") != 0) | (col("dither_fsw_nm") != 0)
        rows.append({"wheel": i, "rms_diff_nm": float(np.sqrt(np.mean(d * d))),
                     "max_abs_diff_nm": float(np.max(np.abs(d))),
                     "cycles_differing": int(np.count_nonzero(_as_bits(cmd_r) != _as_bits(cmd_l))),
                     "offset_on_s_logged": float(np.count_nonzero(lg("offset_nm")) * period),
                     "offset_on_s_replayed": float(np.count_nonzero(col("offset_nm")) * period),
                     "dither_on_s_logged": float(np.count_nonzero(dith_l) * period),
                     "dither_on_s_replayed": float(np.count_nonzero(dith_r) * period)})
    return rows


def whatif_plot(log_data, records: list, wheels: list[int], path: Path, title: str) -> Path:
    """PNG of the logged and replayed command streams of ``wheels`` (one panel each)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = log_data.data["t_s"].astype(np.float64)
    fig, axes = plt.subplots(len(wheels), 1, figsize=(10, 3.2 * len(wheels)), sharex=True, squeeze=False)
    for ax, i in zip(axes[:, 0], wheels, strict=False):
        ax.step(t, log_data.data[W("cmd_torque_nm", i)].astype(np.float64), where="post", label="logged", lw=1.2)
        ax.step(t, [r[W("cmd_torque_nm", i)] for r in records], where="post", label="replayed", lw=1.0, ls="--")
        inw = log_data.data[W("in_window", i)].astype(bool)
        if inw.any():
            ax.fill_between(t, 0, 1, where=inw, step="post", color="0.85", transform=ax.get_xaxis_transform(),
                            label="tach in window (logged)")
        ax.set_ylabel(f"wheel {i} cmd [N-m]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("mission time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_records(path: Path, meta: dict, columns: list[str], records: list, *, text_columns=(),
                  extra: dict | None = None) -> Path:
    """Write records as a telemetry log, atomically (temp file, then rename over ``path``)."""
    from rwdither.fsw.telemetry.log import TelemetryLogWriter

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    w = TelemetryLogWriter(tmp, meta, columns, fsync_every=1 << 30, text_columns=text_columns, overwrite=True)
    try:
        for k, r in enumerate(records):
            if extra:
                r = {**r, **{c: v[k] for c, v in extra.items()}}
            w.write({c: r[c] for c in columns})
    except BaseException:
        w.close()
        tmp.unlink(missing_ok=True)     # stopped or failed: no half-written temp file left beside it
        raise
    w.close()
    os.replace(tmp, path)
    return path


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------

def _fail(msg: str) -> int:
    print(f"rwdither replay: {msg}", file=sys.stderr)
    return ExitCode.BAD_INPUT


def main(args) -> int:
    from rwdither.fsw.telemetry.log import LogError
    from rwdither.ground.logs import ReplayError
    from rwdither.tools.signals import own_children, stop_line, stop_signals

    # Ctrl-C, SIGTERM, SIGHUP: the pieces' processes killed and reaped, one line, exit 128 + the signal
    with own_children(), stop_signals() as stop:
        try:
            kind = log_kind(args.log)
            if kind == "telemetry":
                from rwdither.fsw.loop import paused_gc
                with paused_gc():          # a day's log is millions of small objects: no collection passes
                    return _main_telemetry(args)
            if kind == "can":
                return _main_can(args)
            return _main_tach_csv(args)
        except (ReplayInputError, LogError, ReplayError) as e:   # ReplayError is a LogError
            return _fail(str(e))
        except cfgmod.ConfigError as e:
            return _fail(f"config error: {e}")
        except KeyboardInterrupt:
            sys.stdout.flush()
            print(stop_line("replay", stop, f"the replay of {args.log} did not finish: no comparison made, "
                                            f"no result"), file=sys.stderr)
            return stop.exit_code()


def _other_config(args, meta: dict):
    """The config to replay with: --config (with the log's case applied if it has it) and --set."""
    if args.config:
        cfg = cfgmod.load(args.config)
        case = meta.get("case")
        if case and case in cfg.cases:
            cfg = cfg.with_case(case)
    else:
        cfg = None
    return cfg


def _main_telemetry(args) -> int:
    from rwdither.backends.replay import wheel_count
    from rwdither.fsw.app import output_columns, record_columns
    from rwdither.fsw.telemetry.checkpoints import (
        CHECKPOINT_EVERY_CYCLES,
        CheckpointError,
        checkpoints_path_for,
        read_checkpoints,
    )
    from rwdither.fsw.telemetry.events_log import event_rows, events_path_for, read_events
    from rwdither.fsw.telemetry.log import make_meta
    from rwdither.ground.logs import read_log
    from rwdither.tools.cliutil import held_log_records
    with held_log_records():            # a torn last line is reported once, below, not also by the reader
        log_data = read_log(args.log)
    path = log_data.path
    if log_data.truncated:
        msg = "; ".join(log_data.warnings)
        if not args.force:
            raise ReplayInputError(f"truncated log: {msg} (pass --force to replay the "
                                   f"{log_data.n_records} complete records)")
        print(f"rwdither replay: warning: {msg}", file=sys.stderr)
    meta = log_data.meta
    if "config" not in meta:
        raise ReplayInputError(f"{path}:2: the meta line holds no 'config' (not a flight-software log?)")
    try:
        log_cfg = cfgmod.from_mapping(meta["config"])
    except cfgmod.ConfigError as e:
        raise ReplayInputError(f"{path}:2: the logged config does not validate: {e}") from None
    logged_hash = meta.get("config_hash")
    if logged_hash != log_cfg.hash and not args.force:
        raise ReplayInputError(f"{path}:2: the logged config hashes to {log_cfg.hash} but the meta says "
                               f"config_hash {logged_hash!r} (edited or corrupt meta; --force replays anyway)")
    n = wheel_count(log_data)
    if n < 1:
        raise ReplayInputError(f"{path}:3: no tach_t_s_0 column: not a flight-software telemetry log")
    missing = [c for c in record_columns(n) if c not in log_data.data]
    if missing:
        raise ReplayInputError(f"{path}:3: column(s) missing for a {n}-wheel record: {', '.join(missing)}")
    cfg = _other_config(args, meta) or log_cfg
    if args.set:
        cfg = cfg.with_overrides(cfgmod.parse_set(args.set))
    # An explicit --config / --set that changes the config asks for a what-if replay. It is
    # compared with the config rebuilt from the meta (not with the meta's hash, which --force may
    # have let through as corrupt): without --config / --set a replay is always a regression check.
    what_if = bool(args.config or args.set) and cfg.hash != log_cfg.hash
    warnings = list(log_data.warnings)
    needs_records = what_if or args.out or args.update_reference or args.realtime
    cp_path = checkpoints_path_for(path)
    run: ReplayRun | OutputRun
    cp_sink: CheckpointSink | None = None
    if args.jobs is not None and args.jobs < 1:
        raise ReplayInputError(f"--jobs: must be >= 1, got {args.jobs}")
    if needs_records:
        # a log written from this replay (--out, --update-reference) gets its checkpoints at the
        # normal interval, whatever the input's checkpoints are (one at record 1 is no interval)
        cp_sink = CheckpointSink(CHECKPOINT_EVERY_CYCLES)
        run = replay_log(log_data, cfg, n_wheels=n, realtime=args.realtime, sinks=(cp_sink,))
    else:
        cps: dict = {}
        jobs = args.jobs if args.jobs is not None else usable_cores()
        if jobs > 1 and cp_path.exists():
            try:
                ck = read_checkpoints(cp_path)
                cps = ck.states
                cp_warnings = ck.warnings
            except CheckpointError as e:
                cp_warnings = [f"{e} (replayed in one piece)"]
            warnings += cp_warnings
            if not args.json:            # --json carries them in "warnings"
                for w in cp_warnings[:3]:
                    print(f"rwdither replay: warning: {w}", file=sys.stderr)
                if len(cp_warnings) > 3:
                    print(f"rwdither replay: warning: {len(cp_warnings) - 3} more checkpoint lines skipped",
                          file=sys.stderr)
        run = replay_outputs(log_data, cfg, n_wheels=n, checkpoints=cps, jobs=jobs)
    res: dict = {"log": path, "kind": "telemetry", "case": meta.get("case"), "cycles": run.n_cycles, "wheels": n,
                 "config_hash_log": logged_hash, "config_hash_replay": cfg.hash, "what_if": what_if,
                 "wall_s": run.wall_s, "cycles_per_s": run.n_cycles / run.wall_s if run.wall_s > 0 else None,
                 "differences": None, "counters": dict(run.counters), "warnings": warnings,
                 "pieces": [pc.as_dict() for pc in run.pieces]}
    d = None
    if args.diff or what_if:
        d = diff_columns(log_data, run.columns(output_columns(n)), output_columns(n))
        res.update({"differences": d.differences, "cycles_with_differences": d.cycles_with_differences,
                    "first_difference_cycle": d.first[0]["cycle"] if d.first else None,
                    "per_field": d.per_field, "first": d.first})
    ev_path = events_path_for(path)
    ev_diff = None
    if (args.diff or what_if) and ev_path.exists():
        ev_diff = diff_events(read_events(ev_path), event_rows(run.cycle_events))
        res.update({"events_log": str(ev_path), "event_differences": ev_diff["differences"],
                    "events_logged": ev_diff["logged"], "events_replayed": ev_diff["replayed"],
                    "first_event_difference": ev_diff["first"]})
    out = Path(args.out) if args.out else None
    if what_if:
        table = whatif_table(log_data, run.columns(output_columns(n)), n)
        res["whatif"] = table
        wheels = [r["wheel"] for r in table if r["cycles_differing"]]
        if wheels:
            out = out or Path("rwdither-out")
            png = whatif_plot(log_data, run.records, wheels, out / f"{Path(path).name.split('.')[0]}.whatif.png",
                              f"what-if replay of {Path(path).name}: config {logged_hash} -> {cfg.hash}")
            res["plot"] = str(png)
    if out is not None:
        rp = out / (Path(path).name.split(".")[0] + REPLAY_SUFFIX)
        m = make_meta(cfg, kind="replay", source=path, case=meta.get("case"),
                      attitude=meta.get("attitude", True))
        if "initial_state" in meta:
            m["initial_state"] = meta["initial_state"]     # replayed from there: so is this log
        res["replayed_log"] = str(write_records(rp, m, record_columns(n), run.records))
        write_events(events_path_for(rp), run.cycle_events)
        assert cp_sink is not None
        cp_sink.write(checkpoints_path_for(rp))
    if args.update_reference:
        cols = log_data.columns
        extra = {c: log_data.data[c].tolist() for c in cols if c not in run.records[0]}
        m = copy.deepcopy(meta)
        m.pop("text_columns", None)
        m.update(make_meta(cfg))
        m["reference_updated_from"] = logged_hash
        write_records(Path(path), m, cols, run.records, text_columns=meta.get("text_columns", []), extra=extra)
        assert cp_sink is not None
        cp_sink.write(cp_path)
        # the events beside it too, when the changed flight code changed them (else left as logged:
        # the logged ones name a drive fault, which a replay cannot)
        logged_events = read_events(ev_path) if ev_path.exists() else None
        if logged_events is None or diff_events(logged_events, event_rows(run.cycle_events))["differences"]:
            write_events(ev_path, run.cycle_events)
        res["reference_updated"] = path
    if args.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        _print_telemetry(res, d)
    found = (d is not None and d.differences) or (ev_diff is not None and ev_diff["differences"])
    if found and not what_if and not args.update_reference:
        return ExitCode.DIFF_FOUND
    return 0


def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _print_telemetry(res: dict, d) -> None:
    rate = f"{res['cycles_per_s']:.0f} cycles/s" if res["cycles_per_s"] else "-"
    print(f"rwdither replay: {res['cycles']} cycles, {res['wheels']} wheel(s) of {res['log']} "
          f"in {res['wall_s']:.2f} s ({rate}); config {res['config_hash_replay']}"
          + (f" (what-if; log: {res['config_hash_log']})" if res["what_if"] else ""))
    pieces = res.get("pieces") or []
    if len(pieces) > 1:
        kids = sum(1 for pc in pieces if pc["where"] == "child")
        print(f"in {len(pieces)} pieces from the log's checkpoints, {kids} of them in another process")
    for pc in pieces:
        if pc["rerun"]:
            print(f"records {pc['first']}..{pc['end'] - 1} replayed again from the verified state: {pc['why']}")
    if d is not None:
        if d.differences == 0:
            print(f"diff: 0 differences over {len(d.fields)} fields x {d.cycles} cycles (bit for bit)")
        else:
            print(f"diff: {d.differences} differences in {d.cycles_with_differences} of {d.cycles} cycles "
                  f"(first {len(d.first)} shown)")
            print(f"{'cycle':>8}  {'field':<22}{'logged':>26}{'replayed':>26}")
            for x in d.first:
                print(f"{x['cycle']:>8}  {x['field']:<22}{_fmt(x['logged']):>26}{_fmt(x['replayed']):>26}")
            print("per field: " + ", ".join(f"{k} {v}" for k, v in d.per_field.items()))
    if res.get("events_log") is not None:
        if res["event_differences"] == 0:
            print(f"events: 0 differences over {res['events_logged']} events ({res['events_log']})")
        else:
            print(f"events: {res['event_differences']} differences ({res['events_logged']} logged, "
                  f"{res['events_replayed']} replayed); first: {res['first_event_difference']}")
    if res.get("whatif"):
        print()
        print(f"{'wheel':>5}{'rms dcmd [N-m]':>16}{'max dcmd [N-m]':>16}{'cycles':>8}"
              f"{'offset on [s]':>20}{'dither on [s]':>20}")
        print(f"{'':>5}{'':>16}{'':>16}{'':>8}{'logged':>10}{'replayed':>10}{'logged':>10}{'replayed':>10}")
        for r in res["whatif"]:
            print(f"{r['wheel']:>5}{r['rms_diff_nm']:>16.3e}{r['max_abs_diff_nm']:>16.3e}{r['cycles_differing']:>8}"
                  f"{r['offset_on_s_logged']:>10.1f}{r['offset_on_s_replayed']:>10.1f}"
                  f"{r['dither_on_s_logged']:>10.1f}{r['dither_on_s_replayed']:>10.1f}")
        print("note: open-loop replay: the logged inputs do not respond to the changed commands")
    if res.get("plot"):
        print(f"plot: {res['plot']}")
    if res.get("replayed_log"):
        print(f"replayed log: {res['replayed_log']}")
    if res.get("reference_updated"):
        print(f"reference updated: {res['reference_updated']}")


@dataclass
class CanReplayRun:
    """What ``replay_can`` produced: one record and one command per control cycle, the listen-only
    driver (``counters``, ``listen_counters``, ``fault_history``), the player's ``stats``, and
    statistics over every decoded TPDO1 / RPDO1 (all drive cycles, not only the control ones)."""

    records: list
    commands: list
    wheel: object
    stats: object
    complete: bool
    received: int
    control_period_s: float
    sync_period_s: float | None
    wall_s: float
    tach_samples: int = 0
    tach_rate_min_rad_s: float | None = None
    tach_rate_max_rad_s: float | None = None
    target_torque_max_abs_nm: float | None = None
    emcy_codes: list = field(default_factory=list)
    events: list = field(default_factory=list)


class _DecodedStats:
    """Min/max over the TPDO1 samples (re-quantized tach) and RPDO1 targets the driver decodes."""

    def __init__(self, fmt) -> None:
        self.fmt = fmt
        self.n = 0
        self.rate_min = self.rate_max = self.target_max = None

    def sample(self, tach, _torque) -> None:
        r = self.fmt.decode(tach.counts, tach.sign)
        self.n += 1
        self.rate_min = r if self.rate_min is None else min(self.rate_min, r)
        self.rate_max = r if self.rate_max is None else max(self.rate_max, r)

    def target(self, _t_s, _cw, torque_nm) -> None:
        a = abs(torque_nm)
        self.target_max = a if self.target_max is None else max(self.target_max, a)


def replay_can(path, cfg, params=None, *, channel: str | None = None, realtime: bool = False,
               request=None, wait_s: float = 5.0, other_nodes=()) -> CanReplayRun:
    """A raw CAN log through the CAN driver and the flight code (REQ RPL-006).

    ``drivers.replay.CanLogPlayer`` sends the logged frames, in order, stamped with their logged
    times (mission time 0 at the log's first frame), onto a python-can ``virtual`` bus on
    ``channel`` (default: a new unique one), where ``drivers.can_decoder.ListenOnlyCanWheel(params)``
    decodes them with the live driver's TPDO1 / EMCY / heartbeat handling. A ``SimClock`` follows the
    logged timeline. Control cycle ``j`` is at ``t_j = t_sync0 + j / controller.rate_hz`` (the
    first SYNC is the first drive cycle; cycles up to the last SYNC): every frame up to half a
    drive period after ``t_j`` is sent and handled first (so the TPDO1 answering the SYNC at
    ``t_j`` is in, the next SYNC is not, as on the bench), then a one-wheel ``FlightSoftware``
    (no attitude control) steps at ``t_j`` with the driver's ``read_tach()`` (velocity actual
    re-quantized to ``cfg``'s tach word), ``read_drive_torque()`` as the torque input, the
    driver's fault as ``drive_faults`` and ``request(t_j)`` (default 0 N-m) as the request; its
    command is written to the driver (which sends nothing) and kept. ``params``: the ``can``
    section of the run that made the log (``can_params()`` by default); node id, velocity unit
    and scale and the rated torque must match it. Deterministic: the records are a function of
    the log, ``cfg``, ``params`` and ``request``.
    """
    import dataclasses
    import uuid

    from rwdither.backends.replay import CanLogBackend
    from rwdither.drivers import cia402 as C
    from rwdither.drivers.base import DriverError
    from rwdither.drivers.can_decoder import ListenOnlyCanWheel
    from rwdither.drivers.canopen_wheel import can_params
    from rwdither.fsw.app import FlightSoftware, FlightTables
    from rwdither.fsw.clock import SimClock
    from rwdither.fsw.loop import FlightLoop
    from rwdither.fsw.telemetry.recorder import ColumnSink
    from rwdither.ground.can_logs import CanLogPlayer

    params = params if params is not None else can_params()
    channel = channel or f"rwdither-replay-{uuid.uuid4().hex[:12]}"
    params = dataclasses.replace(params, interface="virtual", channel=channel, can_log_path="")
    fmt = cfg.tach_format()
    player = CanLogPlayer(path, channel, realtime=realtime)      # a bad log raises before any bus work
    sync_t = [t for m, t in zip(player.msgs, player.times_s, strict=False)
              if m.arbitration_id == C.COB_SYNC and not (m.is_extended_id or m.is_error_frame or m.is_remote_frame)]
    sync_period = float(np.median(np.diff(sync_t))) if len(sync_t) > 1 else None
    half = 0.5 * (sync_period if sync_period else 1.0 / params.cycle_hz)
    period = 1.0 / cfg.controller.rate_hz
    clock = SimClock(0.0)
    try:
        wheel = ListenOnlyCanWheel(params, fmt, clock)
        for n in other_nodes:           # other devices on the bus (a CiA 404 sensor): not the drive's
            wheel.share_cob_ids(C.node_cob_ids(n))
    except DriverError as e:
        player.close()
        raise ReplayInputError(f"{path}: {e}") from e
    dec = _DecodedStats(fmt)
    wheel.on_sample, wheel.on_target = dec.sample, dec.target
    fsw = FlightSoftware(FlightTables.from_config(cfg, attitude=False), 1)
    keep = ColumnSink(1)
    t0 = time.perf_counter()
    try:
        try:
            wheel.start()
        except DriverError as e:
            raise ReplayInputError(f"{path}: {e}") from e
        be = CanLogBackend(player, wheel, clock, sync_t, period, half, wait_s, request)
        loop = FlightLoop(fsw, be, SimClock(sync_t[0] if sync_t else 0.0), cfg.controller.rate_hz,
                          t0_s=sync_t[0] if sync_t else 0.0, sinks=[keep])
        loop.run(be.n_cycles)
        be.finish()
        complete = be.complete
        commands = be.commands
        records = keep.records()
    finally:
        wheel.stop()
        player.close()
    emcy = sorted(f"0x{code:04X}" for code in wheel.emcy_counts)
    return CanReplayRun(records, commands, wheel, player.stats, complete, wheel.frames_seen, period, sync_period,
                        time.perf_counter() - t0, dec.n, dec.rate_min, dec.rate_max, dec.target_max, emcy,
                        [e for e in keep.events])


def _main_can(args) -> int:
    """Send a raw CAN log onto a virtual bus, decode it with a ListenOnlyCanWheel, fly it."""
    from rwdither.drivers.canopen_wheel import can_params
    from rwdither.fsw.app import record_columns
    from rwdither.fsw.interfaces import Mode
    from rwdither.fsw.telemetry.log import make_meta

    if args.diff or args.update_reference:
        raise ReplayInputError(f"{args.log}: --diff/--update-reference apply to telemetry logs, not raw CAN "
                               f"logs (--out writes the replayed records as a telemetry log)")
    sets = cfgmod.parse_set(args.set) if args.set else {}
    can_set = sets.pop("can", {}) or {}
    params = can_params(can_set)
    cfg = cfgmod.load(args.config) if args.config else cfgmod.load()
    if sets:
        cfg = cfg.with_overrides(sets)
    bad = [n for n in args.other_node if not 1 <= n <= 127 or n == params.node_id]
    if bad:
        raise ReplayInputError(f"--other-node {bad[0]}: must be a CANopen node id 1-127 other than the drive's "
                               f"({params.node_id})")
    run = replay_can(args.log, cfg, params, channel=args.channel, realtime=args.realtime,
                     other_nodes=args.other_node)
    st, w, recs = run.stats, run.wheel, run.records
    c, lc = w.counters, w.listen_counters
    period = run.control_period_s
    cmd = [r["cmd_torque_nm_0"] for r in recs]
    safe = next((k for k, r in enumerate(recs) if r["mode"] == int(Mode.SAFE)), None)
    res = {"log": st.path, "kind": "can", "channel": st.channel, "messages": st.messages,
           "received": run.received, "complete": run.complete,
           "first_timestamp_s": st.first_timestamp_s, "last_timestamp_s": st.last_timestamp_s,
           "by_kind": st.by_kind, "reordered_frames": st.reordered, "wall_s": run.wall_s,
           "node_id": params.node_id,
           "decoded": {"received": run.received, "tpdo1": c["tpdo_rx"], "rpdo1": lc["rpdo"], "sync": lc["sync"],
                       "emcy": c["emcy"], "heartbeat": c["heartbeat_rx"], "malformed": c["malformed"],
                       "other": c["unexpected"] + c["error_frames"], "unexpected": c["unexpected"],
                       "error_frames": c["error_frames"], "nmt": lc["nmt"], "sdo_rx": lc["sdo_rx"],
                       "master_heartbeat": lc["master_heartbeat"], "other_nodes": lc["other_nodes"]},
           "tach_samples": run.tach_samples, "tach_rate_min_rad_s": run.tach_rate_min_rad_s,
           "tach_rate_max_rad_s": run.tach_rate_max_rad_s, "target_torque_max_abs_nm": run.target_torque_max_abs_nm,
           "emcy_codes": run.emcy_codes,
           "cycles": len(recs), "control_period_s": period, "sync_period_s": run.sync_period_s,
           "config_hash": cfg.hash, "drive_fault": w.fault,
           "fault_history": [{"t_s": t, "fault": f} for t, f in w.fault_history],
           "safe_from_cycle": safe,
           "in_window_cycles": int(sum(r["in_window_0"] for r in recs)),
           "offset_on_s": float(sum(1 for r in recs if r["offset_nm_0"] != 0.0) * period),
           "dither_on_s": float(sum(1 for r in recs if r["dither_enabled_0"] or r["dither_fsw_nm_0"] != 0.0) * period),
           "max_abs_cmd_nm": float(max((abs(x) for x in cmd), default=0.0)),
           "tach_rejects": recs[-1]["tach_rejects"] if recs else 0}
    warnings = []
    if run.sync_period_s and abs(run.sync_period_s * params.cycle_hz - 1.0) > 0.2:
        warnings.append(f"the log's SYNC period {run.sync_period_s:.4g} s is not can.cycle_hz "
                        f"{params.cycle_hz:g} Hz (was the log stamped on another time base?)")
    if not recs:
        warnings.append("no SYNC frame in the log: no drive cycle, the flight code did not run")
    res["warnings"] = warnings
    if args.out and recs:
        out = Path(args.out)
        lp = out / (Path(args.log).name.split(".")[0] + REPLAY_SUFFIX)
        meta = make_meta(cfg, kind="can_replay", source=str(args.log), attitude=False)
        res["output_log"] = str(write_records(lp, meta, record_columns(1), recs))
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        span = (st.last_timestamp_s or 0.0) - (st.first_timestamp_s or 0.0)
        print(f"rwdither replay: {st.messages} CAN frames ({span:.3f} s logged) of {st.path} onto virtual "
              f"channel {st.channel!r}; listen-only CAN driver handled {run.received}")
        for k, v in sorted(st.by_kind.items()):
            print(f"  {k:<24}{v:>8}")
        d = res["decoded"]
        print(f"node {params.node_id}: {d['tpdo1']} TPDO1 -> tach samples"
              + (f" ({res['tach_rate_min_rad_s']:.4g} .. {res['tach_rate_max_rad_s']:.4g} rad/s)"
                 if run.tach_samples else "")
              + f", {d['rpdo1']} RPDO1 targets"
              + (f" (max |torque| {res['target_torque_max_abs_nm']:.4g} N-m)" if d["rpdo1"] else "")
              + f", {d['emcy']} EMCY {' '.join(res['emcy_codes'])}, {d['heartbeat']} heartbeats, "
                f"{d['sync']} SYNC, {d['malformed']} malformed, {d['other']} other; "
                f"driver fault: {w.fault or 'none'}")
        print(f"flight code (config {cfg.hash}, one wheel, request 0): {res['cycles']} cycles of {period:g} s; "
              f"tach in window {res['in_window_cycles']} cycles, offset on {res['offset_on_s']:.1f} s, "
              f"dither on {res['dither_on_s']:.1f} s, max |cmd| {res['max_abs_cmd_nm']:.4g} N-m, "
              f"tach rejects {res['tach_rejects']}"
              + (f", SAFE from cycle {safe}" if safe is not None else ""))
        if res.get("output_log"):
            print(f"commands: {res['output_log']}")
    for wmsg in warnings:
        print(f"rwdither replay: warning: {wmsg}", file=sys.stderr)
    if not run.complete:
        print(f"rwdither replay: only {run.received} of {st.messages} frames reached the CAN driver",
              file=sys.stderr)
        return ExitCode.BAD_INPUT
    return 0


def _main_tach_csv(args) -> int:
    from rwdither.backends.replay import CsvTachReplay
    from rwdither.fsw.app import FlightSoftware, FlightTables, record_columns
    from rwdither.fsw.clock import MonotonicClock, SimClock
    from rwdither.fsw.loop import FlightLoop
    from rwdither.fsw.telemetry.log import make_meta
    from rwdither.fsw.telemetry.recorder import ColumnSink
    from rwdither.ground.logs import read_tach_csv

    if args.diff or args.update_reference:
        raise ReplayInputError(f"{args.log}: a plain tach CSV has no logged outputs to --diff or update "
                               f"(replay the log this run writes instead)")
    data = read_tach_csv(args.log)
    cfg = cfgmod.load(args.config) if args.config else cfgmod.load()
    if args.set:
        cfg = cfg.with_overrides(cfgmod.parse_set(args.set))
    src = CsvTachReplay(data, cfg.tach_format())
    tables = FlightTables(cfg.controller, cfg.compensation, cfg.tach_format(), None, cfg.wheel.inertia_kg_m2)
    fsw = FlightSoftware(tables, 1)
    out = Path(args.out or "rwdither-out")
    lp = out / (Path(args.log).name.split(".")[0] + REPLAY_SUFFIX)
    meta = make_meta(cfg, kind="tach_csv_replay", source=str(args.log), attitude=False, tach_source=src.source)
    if args.realtime:
        src.wall = MonotonicClock()
    keep = ColumnSink(1)
    loop = FlightLoop(fsw, src, SimClock(src.times_s[0]), cfg.controller.rate_hz, t0_s=src.times_s[0], sinks=[keep])
    t0 = time.perf_counter()
    loop.run(src.n_cycles)
    recs = keep.records()
    wall_s = time.perf_counter() - t0
    write_records(lp, meta, record_columns(1), recs)
    cmd = np.array([r["cmd_torque_nm_0"] for r in recs])
    t = np.asarray(src.times_s)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / cfg.controller.rate_hz
    res = {"log": str(args.log), "kind": "tach_csv", "cycles": len(recs), "tach_source": src.source,
           "config_hash": cfg.hash, "wall_s": wall_s, "output_log": str(lp),
           "in_window_cycles": int(sum(r["in_window_0"] for r in recs)),
           "offset_on_s": float(sum(1 for r in recs if r["offset_nm_0"] != 0.0) * period),
           "dither_on_s": float(sum(1 for r in recs if r["dither_enabled_0"] or r["dither_fsw_nm_0"] != 0.0)
                                * period),
           "max_abs_cmd_nm": float(np.max(np.abs(cmd))), "tach_rejects": recs[-1]["tach_rejects"],
           "sample_period_s": period, "control_period_s": 1.0 / cfg.controller.rate_hz}
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"rwdither replay: {res['cycles']} tach samples of {args.log} ({src.source}) through one wheel's "
          f"compensation (config {cfg.hash}, no attitude control)")
    print(f"  tach within the window: {res['in_window_cycles']} cycles; offset on {res['offset_on_s']:.1f} s, "
          f"dither on {res['dither_on_s']:.1f} s; max |cmd| {res['max_abs_cmd_nm']:.4g} N-m; "
          f"tach rejects {res['tach_rejects']}")
    if abs(period - res["control_period_s"]) > 0.01 * res["control_period_s"]:
        print(f"  note: samples every {period:.4g} s; the flight code is configured for "
              f"{cfg.controller.rate_hz:g} Hz (cycles run at the sample times)")
    print(f"commands: {lp}")
    return 0
