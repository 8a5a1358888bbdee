"""The replay's pieces (ground side): what a replay of a log produced and how it is kept.

``ReplayRun`` (the recomputed records of ``harness.replay.replay_log``), ``OutputRun`` and ``Piece``
(a replay in pieces from the log's checkpoints, ``harness.replay.replay_outputs``), ``CanReplayRun``
(``harness.replay.replay_can``), the sinks and writers of a replay's outputs (``CheckpointSink``,
``write_events``, ``write_records``), ``log_kind`` (what a file given to ``rwdither replay`` is) and
the pieces' process results (``_collect``). The diff is ``ground.diff``; the command ``tools.replay``.
"""
from __future__ import annotations

import itertools
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rwdither.fsw.errors import ExitCode, RwditherError


class ReplayInputError(RwditherError):
    """Bad input: printed as one message, exit 2."""

    exit_code = ExitCode.BAD_INPUT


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

    def on_cycle(self, rec) -> None:
        self.records += 1
        if self.records % self.every == 0:
            self.points.append((self.records, rec.inputs.t_s, rec.state()))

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
