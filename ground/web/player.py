"""Recorded logs played through the live view's page (``rwdither view LOG``).

``load_segments(paths)`` reads each telemetry log (``ground.logs.read_log``, every value checked),
the high-rate log beside a bench log (``run.hr.csv``) and its event log (``run.events.csv``): one
``Segment`` per log, a bench phase each. ``LogSource`` plays them one after the other on one play
clock (``pos``, seconds from the first log's start; each log's own ``t_s`` on the charts), to each
page on its own: a page's WebSocket GET names where to start and how fast (``/ws?from=S&speed=X``),
a seek or a pause is a new connection, and the player writes to that socket only.
"""
from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rwdither.fsw.telemetry.events_log import events_path_for, read_events
from rwdither.fsw.telemetry.log import LogError, sidecar_path
from rwdither.ground.live import ATTITUDE_ONLY
from rwdither.ground.logs import read_log
from rwdither.ground.web.server import FLUSH_S, Client, encode, enums, schema_message

WINDOW_S = 60.0          # history a page receives at its start or seek point
MAX_ROWS = 2000          # rows of one stream in one message (a fast play is thinned to this)
SPEEDS = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
MIN_SPEED, MAX_SPEED = 0.01, 1000.0


@dataclass
class Stream:
    columns: list[str]
    t: np.ndarray                 # t_s of each row (increasing)
    rows: np.ndarray              # (n, len(columns)) float64


@dataclass
class Segment:
    name: str                     # the bench phase (or the case, or the file's name)
    path: str
    streams: dict[str, Stream]
    events: list[tuple] = field(default_factory=list)     # (cycle, t_s, id, name, severity, text)
    t0: float = 0.0
    t1: float = 0.0
    start: float = 0.0            # on the play clock

    @property
    def duration(self) -> float:
        return self.t1 - self.t0


def _stream(log: Any, hide: frozenset[str]) -> Stream | None:
    if "t_s" not in log.columns:
        raise LogError(f"{log.path}: no t_s column: not a telemetry log the view can play")
    cols = [c for c in log.columns if c not in hide and log.data[c].dtype.kind in "iuf"]
    if not log.n_records:
        return None
    rows = np.column_stack([log.data[c].astype(np.float64) for c in cols])
    return Stream(cols, log.data["t_s"].astype(np.float64), rows)


def _is_record_log(p: Path) -> bool:
    n = p.name.lower()
    return n.endswith(".csv") and not n.endswith((".hr.csv", ".events.csv"))


def _natural(p: Path) -> list:
    import re
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def expand(paths: list[str]) -> list[Path]:
    """The logs named: a file as it is, a directory as every record log in it (natural order:
    ``bench_calibration_0`` .. ``bench_reversal_10``)."""
    out: list[Path] = []
    for s in paths:
        p = Path(s)
        if p.is_dir():
            found = sorted((q for q in p.iterdir() if q.is_file() and _is_record_log(q)), key=_natural)
            if not found:
                raise LogError(f"{p}: no telemetry log in this directory")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise LogError(f"{p}: no such log")
    return out


def load_segment(path: Path) -> Segment:
    log = read_log(path)
    meta = log.meta
    hide = ATTITUDE_ONLY if meta.get("attitude") is False else frozenset()
    streams: dict[str, Stream] = {}
    kind = "hr" if meta.get("kind") == "bench-high-rate" or "cycle" not in log.columns else "cycle"
    st = _stream(log, hide)
    if st is not None:
        streams[kind] = st
    events: list[tuple] = []
    if kind == "cycle":
        hr = sidecar_path(path, ".hr.csv")
        if hr.is_file():
            st = _stream(read_log(hr), frozenset())
            if st is not None:
                streams["hr"] = st
        ev = events_path_for(path)
        if ev.is_file():
            events = read_events(ev)
    name = str(meta.get("phase") or meta.get("case") or path.name)
    seg = Segment(name, str(path), streams, events)
    ts = [s.t for s in streams.values()]
    if ts:
        seg.t0 = min(float(t[0]) for t in ts)
        seg.t1 = max(float(t[-1]) for t in ts)
    return seg


def load_segments(paths: list[str]) -> list[Segment]:
    """Every log named (``expand``), read and checked; ``LogError`` naming the file otherwise."""
    segs = [load_segment(p) for p in expand(paths)]
    segs = [s for s in segs if s.streams]
    if not segs:
        raise LogError(f"{', '.join(paths)}: no records to play")
    pos = 0.0
    for s in segs:
        s.start = pos
        pos += s.duration
    return segs


def _number(text: Any, default: float, lo: float, hi: float) -> float:
    try:
        x = float(text)
    except (TypeError, ValueError):
        return default
    return min(max(x, lo), hi) if math.isfinite(x) else default


class LogSource:
    """Plays ``segments`` to each page on its own (see the module's docstring)."""

    mode = "log"

    def __init__(self, segments: list[Segment], title: str = "", speed: float = 1.0) -> None:
        self.segments = segments
        self.title = title
        self.speed = speed                 # a page that names none starts at this speed
        self.duration = segments[-1].start + segments[-1].duration

    def hello(self, client: Client, pos: float, speed: float) -> dict:
        return {"type": "hello", "mode": self.mode, "title": self.title, "you": client.id, "flush_s": FLUSH_S,
                "enums": enums(), "log": {"duration": self.duration, "pos": pos, "speed": speed, "speeds": list(SPEEDS),
                        "phases": [{"name": s.name, "file": Path(s.path).name, "start": s.start,
                                    "end": s.start + s.duration} for s in self.segments]}}

    def pump(self, clients: Any) -> None:
        pass                               # each page's player sends its own frames

    def _segment_at(self, pos: float) -> int:
        for k, s in enumerate(self.segments):
            if pos < s.start + s.duration:
                return k
        return len(self.segments) - 1

    def _enter(self, client: Client, seg: Segment) -> None:
        client.push(encode({"type": "phase", "phase": seg.name}), keep=True)
        for name, st in seg.streams.items():
            client.push(encode(schema_message(name, st.columns, seg.name)), keep=True)

    @staticmethod
    def _rows(st: Stream, i: int, j: int) -> list:
        if j - i > MAX_ROWS:
            return st.rows[i:j:math.ceil((j - i) / MAX_ROWS)].tolist()
        return st.rows[i:j].tolist()

    async def serve(self, client: Client, query: Any) -> None:
        pos = _number(query.get("from"), 0.0, 0.0, self.duration)
        speed = _number(query.get("speed"), self.speed, MIN_SPEED, MAX_SPEED)
        client.push(encode(self.hello(client, pos, speed)), keep=True)
        k = self._segment_at(pos)
        seg = self.segments[k]
        self._enter(client, seg)
        t = seg.t0 + (pos - seg.start)
        # the window before the start point, then the play from it
        cur = {n: int(np.searchsorted(st.t, t, "right")) for n, st in seg.streams.items()}
        rows = {n: self._rows(st, int(np.searchsorted(st.t, t - WINDOW_S, "left")), cur[n])
                for n, st in seg.streams.items()}
        ev_t = [e[1] for e in seg.events]
        ev_i = int(np.searchsorted(ev_t, t, "right")) if ev_t else 0
        evs = [list(e) for e in seg.events[:ev_i] if e[1] >= t - WINDOW_S]
        client.push(encode({"type": "data", "rows": rows, "events": evs, "pos": pos}),
                    sum(len(r) for r in rows.values()) + len(evs))
        loop = asyncio.get_running_loop()
        last = loop.time()
        while not client.closed:
            await asyncio.sleep(FLUSH_S)
            now = loop.time()
            pos = min(self.duration, pos + speed * (now - last))
            last = now
            while True:
                seg = self.segments[k]
                # at its end a segment is played to its last row (t0 + (t1 - t0) may fall an ulp short)
                t = seg.t1 if pos >= seg.start + seg.duration else seg.t0 + (pos - seg.start)
                rows, n = {}, 0
                for name, st in seg.streams.items():
                    j = int(np.searchsorted(st.t, t, "right"))
                    if j > cur[name]:
                        rows[name] = self._rows(st, cur[name], j)
                        n += len(rows[name])
                        cur[name] = j
                j = int(np.searchsorted(ev_t, t, "right")) if ev_t else 0
                evs = [list(e) for e in seg.events[ev_i:j]]
                ev_i = j
                if n or evs:
                    client.push(encode({"type": "data", "rows": rows, "events": evs, "pos": pos}), n + len(evs))
                if k + 1 < len(self.segments) and pos >= seg.start + seg.duration:
                    k += 1
                    seg = self.segments[k]
                    self._enter(client, seg)
                    cur = {name: 0 for name in seg.streams}
                    ev_t, ev_i = [e[1] for e in seg.events], 0
                    continue
                break
            client.push(encode({"type": "position", "pos": pos}))
            if pos >= self.duration:
                client.push(encode({"type": "end", "pos": pos}), keep=True)
                return
