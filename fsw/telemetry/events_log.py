"""The event log beside each telemetry log (REQ TLM-EVT-001): ``<stem>.events.csv``.

Format (text, UTF-8, one event per line, appended as the loop drains them each cycle)::

    # rwdither-events v1
    cycle,t_s,id,name,severity,text
    152,730.4,5,WINDOW_ENTER,0,"wheel 1: entered the zero-rate window, sign -1"

``cycle`` is the control cycle that emitted the event, ``t_s`` its time (``repr`` float: exact),
``id``/``name``/``severity`` from ``fsw.events`` (severity: 0 diagnostic .. 4 fatal), ``text`` the
formatted message (CSV-quoted). Throttled events are not written (the record's ``events`` column
counts them). A replay recomputes the events and compares them with this file, field by field.
"""
from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable
from pathlib import Path

from rwdither.fsw.telemetry.log import LogError, read_sidecar_text, sidecar_path

EVENTS_MAGIC = "# rwdither-events v1"
EVENTS_HEADER = ["cycle", "t_s", "id", "name", "severity", "text"]
MAX_EVENT_LINE = 4096


class EventLogError(LogError):
    """An event log that cannot be read; the message names the file and line."""


def events_path_for(log_path: str | os.PathLike) -> Path:
    """``run.log.csv`` -> ``run.events.csv``; ``run.csv`` -> ``run.events.csv``."""
    return sidecar_path(log_path, ".events.csv")


class EventLogWriter:
    """Appends events as they are drained; one ``os.write`` per cycle's batch."""

    def __init__(self, path: str | os.PathLike, overwrite: bool = False) -> None:
        self.path = Path(path)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd: int | None = os.open(self.path, flags, 0o644)
        os.write(self._fd, (EVENTS_MAGIC + "\n" + ",".join(EVENTS_HEADER) + "\n").encode())
        self.count = 0

    def write_events(self, cycle: int, events: Iterable[tuple]) -> None:
        if self._fd is None:
            raise ValueError(f"{self.path}: event log is closed")
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        n = 0
        for t_s, eid, name, sev, text in events:
            w.writerow([int(cycle), repr(float(t_s)), int(eid), name, int(sev),
                        str(text).replace("\n", " ").replace("\r", " ")])
            n += 1
        if n:
            os.write(self._fd, buf.getvalue().encode())
            self.count += n

    def close(self) -> None:
        if self._fd is not None:
            try:
                os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = None


def event_rows(cycle_events: Iterable[tuple[int, tuple]]) -> list[tuple]:
    """``(cycle, (t_s, id, name, severity, text))`` pairs -> rows as ``read_events`` returns them."""
    return [(int(c), float(t), int(i), str(n), int(s), str(x).replace("\n", " ").replace("\r", " "))
            for c, (t, i, n, s, x) in cycle_events]


def read_events(path: str | os.PathLike) -> list[tuple]:
    """Rows ``(cycle, t_s, id, name, severity, text)``; ``EventLogError`` naming the line otherwise."""
    p = Path(path)
    lines = read_sidecar_text(p, "event log", EventLogError).split("\n")
    if not lines or lines[0] != EVENTS_MAGIC:
        raise EventLogError(f"{p}:1: missing event-log magic line {EVENTS_MAGIC!r}")
    if len(lines) < 2 or lines[1] != ",".join(EVENTS_HEADER):
        raise EventLogError(f"{p}:2: missing event-log header {','.join(EVENTS_HEADER)!r}")
    body = lines[2:]
    if body and body[-1] == "":
        body.pop()
    rows = []
    reader = csv.reader(body)
    while True:
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as e:         # a CR inside an unquoted field, a NUL, ...
            raise EventLogError(f"{p}:{reader.line_num + 2}: malformed CSV ({str(e)[:80]})") from None
        ln = reader.line_num + 2       # the row's last file line (a quoted field may span lines)
        if len(row) != 6:
            raise EventLogError(f"{p}:{ln}: expected 6 fields, got {len(row)}")
        try:
            rows.append((int(row[0]), float(row[1]), int(row[2]), row[3], int(row[4]), row[5]))
        except ValueError as e:
            raise EventLogError(f"{p}:{ln}: {str(e)[:80]}") from None
    return rows
