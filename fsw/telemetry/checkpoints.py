"""Flight-state checkpoints beside each telemetry log (REQ TLM-CKP-001): ``<stem>.checkpoints.jsonl``.

Every ``CHECKPOINT_EVERY_CYCLES`` records, the sink that writes a telemetry log also writes the
flight code's state (``FlightSoftware.snapshot()``) as it stands *before* the next record's cycle.
A replay can then start a fresh flight code at any checkpoint, so a long log is replayed in pieces
on several cores (``harness.replay``). Format (text, UTF-8, one checkpoint per line)::

    # rwdither-checkpoints v1
    {"record": 3000, "t_s": 1300.0, "state": {"mode": 1, "cycle": 3000, ...}}

``record`` is the 0-based index, in the telemetry log, of the first record after the checkpoint
(= the number of records before it); ``t_s`` the logged cycle time of the record before it (for
people; nothing relies on it); ``state`` the snapshot (JSON; floats as ``repr``, exact).

A checkpoint is never trusted: a piece of replay started from checkpoint ``r`` counts only when
the piece before it, replayed from its own verified start, ends in exactly that state
(``harness.replay``). A stale, edited or corrupt checkpoint therefore costs time (that piece is
replayed again from the verified state), never a wrong result. ``read_checkpoints`` skips a line it
cannot use and says why in ``warnings``; it raises only when the file cannot be read at all.
"""
from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rwdither.fsw.telemetry.log import LogError, read_sidecar_text, sidecar_path

CHECKPOINTS_MAGIC = "# rwdither-checkpoints v1"
CHECKPOINT_EVERY_CYCLES = 3000          # 10 min at 5 Hz: ~0.5 kB per checkpoint, 70 kB a day
MAX_CHECKPOINT_LINE = 1 << 16

log = logging.getLogger(__name__)


def checkpoints_path_for(log_path: str | os.PathLike) -> Path:
    """``run.log.csv`` -> ``run.checkpoints.jsonl``; ``run.csv`` -> ``run.checkpoints.jsonl``."""
    return sidecar_path(log_path, ".checkpoints.jsonl")


class CheckpointWriter:
    """Appends one checkpoint per ``every`` records, as the log's sink counts them.

    ``on_record(fsw, t_s)`` is called by the sink after each record it wrote (``t_s``: that record's
    cycle time, stored for people only); every ``every``-th call writes the state the flight code
    now holds, i.e. before the next record's cycle.
    """

    def __init__(self, path: str | os.PathLike, every: int = CHECKPOINT_EVERY_CYCLES,
                 overwrite: bool = False) -> None:
        if int(every) < 1:
            raise ValueError(f"checkpoint interval must be >= 1 record, got {every}")
        self.path = Path(path)
        self.every = int(every)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd: int | None = os.open(self.path, flags, 0o644)
        os.write(self._fd, (CHECKPOINTS_MAGIC + "\n").encode())
        self.records = 0
        self.count = 0
        self.errors = 0

    def on_record(self, state: Callable[[], dict], t_s: float) -> None:
        """One more record at ``t_s``; every ``every``-th writes ``state()`` (the flight state's
        snapshot, ``CycleRecord.state``)."""
        self.records += 1
        if self.records % self.every == 0:
            self.write(self.records, t_s, state())

    def write(self, record: int, t_s: float, state: dict) -> None:
        """One checkpoint line. A file-system error is counted in ``errors`` and logged, not raised:
        a lost checkpoint costs a replay time, never a record, so the loop goes on."""
        if self._fd is None:
            raise ValueError(f"{self.path}: checkpoint file is closed")
        b = (json.dumps({"record": int(record), "t_s": t_s, "state": state}, separators=(",", ":")) + "\n").encode()
        try:
            n = os.write(self._fd, b)
            while n < len(b):            # a short write (disk nearly full): finish it
                n += os.write(self._fd, b[n:])
        except OSError as e:
            self.errors += 1
            log.error("checkpoints %s: record %d not written: %s", self.path, record, e)
            return
        self.count += 1

    def close(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            for op in (os.fsync, os.close):
                try:
                    op(fd)
                except OSError as e:
                    self.errors += 1
                    log.error("checkpoints %s: %s failed: %s", self.path, op.__name__, e)


@dataclass
class Checkpoints:
    """The usable checkpoints of a file, by record index (ascending), and what was skipped."""

    path: Path
    states: dict[int, dict] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def records(self) -> list[int]:
        return sorted(self.states)


class CheckpointError(LogError):
    """A checkpoint file that cannot be read at all (missing magic line, not text, unreadable)."""


def read_checkpoints(path: str | os.PathLike) -> Checkpoints:
    """The checkpoints of ``path``: each line a JSON object with an integer ``record`` >= 1 and a
    ``state`` object. A line that is not (malformed JSON, too long, a duplicated record, a torn last
    line) is skipped with a warning naming its line; ``CheckpointError`` if the file is unreadable."""
    p = Path(path)
    lines = read_sidecar_text(p, "checkpoints", CheckpointError).split("\n")
    if lines[0] != CHECKPOINTS_MAGIC:
        raise CheckpointError(f"{p}:1: missing checkpoint magic line {CHECKPOINTS_MAGIC!r}")
    out = Checkpoints(p)
    body = lines[1:]
    torn = bool(body) and body[-1] != ""
    if not torn and body:
        body.pop()
    for k, line in enumerate(body):
        ln = k + 2
        if torn and k == len(body) - 1:
            out.warnings.append(f"{p}:{ln}: torn last line (no newline): skipped")
            break
        if len(line) > MAX_CHECKPOINT_LINE:
            out.warnings.append(f"{p}:{ln}: line longer than {MAX_CHECKPOINT_LINE} characters: skipped")
            continue
        try:
            obj = json.loads(line)
        except (ValueError, RecursionError) as e:
            out.warnings.append(f"{p}:{ln}: not JSON ({str(e)[:60]}): skipped")
            continue
        rec = obj.get("record") if isinstance(obj, dict) else None
        state = obj.get("state") if isinstance(obj, dict) else None
        if type(rec) is not int or rec < 1 or not isinstance(state, dict):
            out.warnings.append(f"{p}:{ln}: not a checkpoint (an integer 'record' >= 1 and a 'state' "
                                f"object): skipped")
            continue
        if rec in out.states:
            out.warnings.append(f"{p}:{ln}: record {rec} checkpointed twice: both skipped")
            out.states[rec] = {}          # marked unusable; removed below
            continue
        out.states[rec] = state
    out.states = {r: s for r, s in out.states.items() if s}
    return out
