"""A telemetry log exported to open formats: MCAP (Foxglove, PlotJuggler) and Parquet (pandas,
PlotJuggler, any Arrow reader); docs/viewing.md, "Export to MCAP and Parquet".

The log (``ground.logs.read_log``, every value checked; a torn or corrupt log is one ``LogError``),
the event log beside it and, for a bench log, its high-rate stream beside it are written as:

- **MCAP**: one JSON channel per group, each with a JSON schema (every field's type, unit and
  meaning): ``/vehicle`` (the vehicle channels of the record), ``/wheel/<i>`` (wheel ``i``'s
  channels, unsuffixed, with the record's ``cycle`` and ``t_s``), ``/events``, ``/bench/high_rate``.
  A log that is not the flight record (a coastdown log, a foreign CSV) is one channel, ``/log``
  (``/bench/high_rate`` for a high-rate log). The meta (config, code version) is MCAP metadata
  ``rwdither``. A message's log time is its ``t_s`` in nanoseconds after the Unix epoch (mission
  time 0 is 1970-01-01T00:00:00Z), less ``log_time_origin_s`` when the log holds a negative time,
  clamped to MCAP's unsigned 64 bits; the exact ``t_s`` is in every message.
- **Parquet**: the record as one table (int64, float64 and string columns, as the log reads), each
  field's unit and meaning in its field metadata, the meta, units and config in the schema
  metadata; the events and the high-rate stream as files beside it (``run.events.parquet``,
  ``run.hr.parquet``).

Both round-trip: :func:`read_mcap` and :func:`read_parquet` give back every record's values
exactly (floats bit for bit: a float is written as ``repr``, the shortest string that parses to the
same float64; NaN, which a log never holds, as JSON ``null``, read back as NaN).
"""
from __future__ import annotations

import heapq
import json
import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rwdither.fsw.telemetry.channels import VEHICLE, WHEEL, Channel
from rwdither.fsw.telemetry.events_log import EVENTS_HEADER, events_path_for, read_events
from rwdither.fsw.telemetry.log import LogError, sidecar_path
from rwdither.ground.logs import LogData, read_log

FORMATS = ("mcap", "parquet")
SUFFIX = {"mcap": ".mcap", "parquet": ".parquet"}
HIGH_RATE_KIND = "bench-high-rate"
META_NAME = "rwdither"            # the MCAP metadata record, and the prefix of the Parquet schema metadata keys
_ROWS_PER_CHUNK = 20000           # records encoded at a time (bounds the memory of the message strings)
_U64_TOP = float(np.nextafter(2.0 ** 64, 0.0))   # the largest float below 2**64: the last log time in ns

_VEHICLE = {c.name: c for c in VEHICLE}
_WHEEL = {c.name: c for c in WHEEL}
_EVENT_DOCS = {"cycle": ("-", "control cycle that emitted the event"), "t_s": ("s", "event time"),
               "id": ("-", "event id (fsw.events)"), "name": ("-", "event name"),
               "severity": ("-", "0 diagnostic .. 4 fatal"), "text": ("-", "formatted message")}
_EVENT_TYPES = {"cycle": "integer", "t_s": "number", "id": "integer", "name": "string", "severity": "integer",
                "text": "string"}
_HR_DOCS = {"t_s": "drive tick time", "rate_rad_s": "drive-reported wheel rate", "tach_counts": "tach magnitude counts",
            "tach_sign": "tach sign bit (1 = negative)", "reaction_torque_nm": "measured reaction torque (held)",
            "drive_torque_nm": "drive-reported motor torque", "motor_torque_nm": "commanded motor torque",
            "fault": "1 = backend fault latched this tick"}
_SUFFIX_UNITS = (("_rad_s", "rad/s"), ("_nm", "N-m"), ("_rad", "rad"), ("_hz", "Hz"), ("_s", "s"))


def unit_of(column: str) -> tuple[str, str]:
    """``(unit, meaning)`` of a log column: the channel dictionary's for a record column, else by its
    name's unit suffix (``_s``, ``_nm``, ``_rad_s``, ...; ``""`` when the name says none)."""
    c = _VEHICLE.get(column)
    if c is None:
        base, _, idx = column.rpartition("_")
        c = _WHEEL.get(base) if idx.isdigit() else None
    if c is not None:
        return c.unit, c.doc
    c = _WHEEL.get(column)                      # an unsuffixed wheel channel (a one-wheel coastdown log)
    doc = _HR_DOCS.get(column, c.doc if c is not None else "")
    if c is not None:
        return c.unit, doc
    for suffix, unit in _SUFFIX_UNITS:
        if column.endswith(suffix):
            return unit, doc
    return ("-" if column in _HR_DOCS else ""), doc


# ------------------------------------------------------------------------------------------------
# groups: which columns go to which channel
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Group:
    """One channel: message ``fields`` taken from log ``columns`` (same order), with JSON ``types``."""

    topic: str
    schema_name: str
    fields: tuple[str, ...]
    columns: tuple[str, ...]
    types: tuple[str, ...]            # "integer", "number" or "string"
    units: tuple[str, ...] = ()
    docs: tuple[str, ...] = ()

    def schema(self) -> dict:
        """The group's JSON schema (a field's unit and meaning in its ``description``)."""
        props = {}
        for i, (f, t) in enumerate(zip(self.fields, self.types, strict=True)):
            unit = self.units[i] if self.units else ""
            doc = self.docs[i] if self.docs else ""
            desc = f"{doc} [{unit}]" if doc and unit else (doc or (f"[{unit}]" if unit else ""))
            props[f] = {"type": t, **({"description": desc} if desc else {})}
        return {"title": self.schema_name, "type": "object", "properties": props, "required": list(self.fields)}


def _json_type(a: np.ndarray) -> str:
    return "integer" if a.dtype.kind in "iub" else "number" if a.dtype.kind == "f" else "string"


def _kind_type(c: Channel) -> str:
    return "integer" if c.kind is int else "number"


def _wheel_index(column: str) -> tuple[str, int] | None:
    base, _, idx = column.rpartition("_")
    if base in _WHEEL and idx.isdigit() and str(int(idx)) == idx:
        return base, int(idx)
    return None


def record_groups(columns: Sequence[str], types: Mapping[str, str], kind: str | None = None) -> list[Group]:
    """The channels of a log with ``columns`` (JSON ``types`` per column). The flight record (every
    column a vehicle channel or an indexed wheel channel, ``t_s`` among them) is split into
    ``/vehicle`` and ``/wheel/<i>`` (each wheel message with the record's ``cycle`` and ``t_s``);
    any other log is one channel, ``/bench/high_rate`` for a high-rate log, else ``/log``."""
    cols = list(columns)
    wheels: dict[int, list[tuple[str, str]]] = {}
    split = "t_s" in cols and kind != HIGH_RATE_KIND
    for c in cols:
        if c in _VEHICLE:
            continue
        w = _wheel_index(c)
        if w is None:
            split = False
            break
        wheels.setdefault(w[1], []).append((w[0], c))

    def group(topic: str, name: str, fields: Sequence[str], cs: Sequence[str]) -> Group:
        ud = [unit_of(c) for c in cs]
        return Group(topic, name, tuple(fields), tuple(cs), tuple(types[c] for c in cs),
                     tuple(u for u, _ in ud), tuple(d for _, d in ud))

    if not split:
        hr = kind == HIGH_RATE_KIND
        topic, name = ("/bench/high_rate", "rwdither.BenchHighRate") if hr else ("/log", "rwdither.Log")
        return [group(topic, name, cols, cols)]
    vehicle = [c for c in cols if c in _VEHICLE]
    out = [group("/vehicle", "rwdither.Vehicle", vehicle, vehicle)]
    context = [c for c in ("cycle", "t_s") if c in cols]
    for i in sorted(wheels):
        fields = context + [f for f, _ in wheels[i]]
        out.append(group(f"/wheel/{i}", "rwdither.Wheel", fields, context + [c for _, c in wheels[i]]))
    return out


def live_record_groups(n_wheels: int) -> list[Group]:
    """The channels of the flight record of ``n_wheels`` wheels, typed by the channel dictionary (what
    the live server advertises before any value is known)."""
    from rwdither.fsw.telemetry.channels import record_columns
    types = {c.name: _kind_type(c) for c in VEHICLE}
    for i in range(n_wheels):
        types.update({f"{c.name}_{i}": _kind_type(c) for c in WHEEL})
    return record_groups(record_columns(n_wheels), types)


def events_group() -> Group:
    return Group("/events", "rwdither.Event", tuple(EVENTS_HEADER), tuple(EVENTS_HEADER),
                 tuple(_EVENT_TYPES[c] for c in EVENTS_HEADER), tuple(_EVENT_DOCS[c][0] for c in EVENTS_HEADER),
                 tuple(_EVENT_DOCS[c][1] for c in EVENTS_HEADER))


def high_rate_group(columns: Sequence[str], types: Mapping[str, str]) -> Group:
    return record_groups(columns, types, HIGH_RATE_KIND)[0]


# ------------------------------------------------------------------------------------------------
# JSON messages, column-wise
# ------------------------------------------------------------------------------------------------
def _encoded(a: np.ndarray | Sequence[Any], t: str) -> list[str]:
    """One column's values as JSON texts (an integer as digits, a float as ``repr``, a non-finite float
    as ``null``, a string JSON-quoted)."""
    vals = a.tolist() if isinstance(a, np.ndarray) else list(a)
    if t == "string":
        return [json.dumps(str(v), ensure_ascii=False) for v in vals]
    if t == "integer":
        return list(map(str, map(int, vals)))
    out = list(map(repr, map(float, vals)))
    arr = np.asarray(vals, dtype=np.float64)
    if arr.size and not np.isfinite(arr).all():
        for k in np.flatnonzero(~np.isfinite(arr)).tolist():
            out[k] = "null"
    return out


def message_template(g: Group) -> str:
    """A ``%``-template of the group's JSON object, one ``%s`` per field (``json.dumps`` quotes the names)."""
    return "{" + ",".join(f"{json.dumps(f)}:%s" for f in g.fields) + "}"


def encode_rows(g: Group, data: Mapping[str, Any], start: int = 0, stop: int | None = None) -> list[bytes]:
    """The group's messages for records ``start:stop`` of ``data`` (column -> values)."""
    cols = [_encoded(data[c][start:stop], t) for c, t in zip(g.columns, g.types, strict=True)]
    tmpl = message_template(g)
    return [(tmpl % parts).encode() for parts in zip(*cols, strict=True)]


def log_time_origin_s(*times: np.ndarray | None) -> float:
    """0, or the earliest time when a stream holds a negative one (MCAP's log time is unsigned)."""
    firsts = [float(np.nanmin(t)) for t in times if t is not None and np.size(t) and not np.isnan(t).all()]
    lo = min(firsts, default=0.0)
    return lo if lo < 0.0 else 0.0


def log_times_ns(t_s: np.ndarray | Sequence[float], origin_s: float = 0.0) -> list[int]:
    """Nanoseconds after ``origin_s`` (clamped to 0 .. 2**64 - 1; NaN: 0): MCAP's and Foxglove's log time."""
    with np.errstate(over="ignore", invalid="ignore"):
        x = (np.asarray(t_s, dtype=np.float64) - origin_s) * 1e9
    x = np.where(np.isnan(x), 0.0, np.clip(x, 0.0, _U64_TOP))
    return np.rint(x).astype(np.uint64).tolist()


# ------------------------------------------------------------------------------------------------
# what an export holds
# ------------------------------------------------------------------------------------------------
@dataclass
class Export:
    """A log with what goes with it: its events (``read_events`` rows) and its high-rate stream."""

    log: LogData
    events: list[tuple] | None = None
    high_rate: LogData | None = None
    sources: list[str] = field(default_factory=list)


def load(path: str | os.PathLike, *, allow_truncated: bool = False) -> Export:
    """The log at ``path`` (a corrupt one is ``LogError``, and a torn one unless ``allow_truncated``),
    the event log beside it when there is one, and for a bench record log the high-rate stream beside
    it when there is one."""
    p = Path(path)
    log = read_log(p, allow_truncated=allow_truncated)
    ex = Export(log, sources=[str(p)])
    kind = log.meta.get("kind")
    if kind == HIGH_RATE_KIND:
        return ex
    ev = events_path_for(p)
    if ev.exists() and ev != p:
        ex.events = read_events(ev)
        ex.sources.append(str(ev))
    hr = sidecar_path(p, ".hr.csv")
    if kind == "bench" and hr.exists() and hr != p:
        h = read_log(hr, allow_truncated=allow_truncated)
        if h.meta.get("kind") != HIGH_RATE_KIND:
            raise LogError(f"{hr}:2: beside the bench log {p.name} but not its high-rate stream "
                           f"(meta kind {h.meta.get('kind')!r}, expected {HIGH_RATE_KIND!r})")
        ex.high_rate = h
        ex.sources.append(str(hr))
    return ex


def _types(log: LogData) -> dict[str, str]:
    return {c: _json_type(log.data[c]) for c in log.columns}


def _events_columns(events: Sequence[tuple]) -> dict[str, list]:
    cols = list(zip(*events, strict=True)) if events else [()] * len(EVENTS_HEADER)
    return {c: list(v) for c, v in zip(EVENTS_HEADER, cols, strict=True)}


def _meta_strings(ex: Export, origin_s: float, groups: Sequence[Group]) -> dict[str, str]:
    m = ex.log.meta
    out = {"meta": json.dumps(m, separators=(",", ":"), allow_nan=False, default=str),
           "code_version": str(m.get("code_version", "")), "config_hash": str(m.get("config_hash", "")),
           "config": json.dumps(m.get("config", {}), separators=(",", ":"), default=str),
           "kind": str(m.get("kind", "")), "columns": json.dumps(ex.log.columns),
           "n_records": str(ex.log.n_records), "log_time_origin_s": repr(origin_s),
           "time_base": "log time = (t_s - log_time_origin_s) in ns after the Unix epoch; t_s is the log's "
                        "mission time (s)",
           "topics": json.dumps({g.topic: list(g.columns) for g in groups}),
           "sources": json.dumps([os.path.basename(s) for s in ex.sources])}
    if ex.high_rate is not None:
        out["high_rate_meta"] = json.dumps(ex.high_rate.meta, separators=(",", ":"), allow_nan=False, default=str)
        out["high_rate_columns"] = json.dumps(ex.high_rate.columns)
    return out


def _atomic(out: Path, write: Callable[[Any], None]) -> None:
    """Write ``out`` through a temporary file beside it, renamed over it when complete (a failed export
    leaves no partial file under the output's name)."""
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()


# ------------------------------------------------------------------------------------------------
# MCAP
# ------------------------------------------------------------------------------------------------
def _stream(groups: Sequence[int], members: Sequence[Group], data: Mapping[str, Any], n: int,
            times: Sequence[int], order: int) -> Iterator[tuple[int, int, int, int, int, bytes]]:
    """(log time, stream order, record, member, group index, message) of one stream, in record order."""
    for a in range(0, n, _ROWS_PER_CHUNK):
        b = min(n, a + _ROWS_PER_CHUNK)
        msgs = [encode_rows(g, data, a, b) for g in members]
        for k in range(b - a):
            for j, gi in enumerate(groups):
                yield times[a + k], order, a + k, j, gi, msgs[j][k]


@dataclass
class Plan:
    """The channels of an export and its messages: ``groups`` in channel order, ``origin_s`` the
    log-time origin (0 unless a time is negative)."""

    ex: Export
    groups: list[Group]
    origin_s: float

    def messages(self) -> Iterator[tuple[int, int, int, bytes]]:
        """``(log time ns, group index, record index, JSON message)`` of every record, event and
        high-rate sample, in log-time order (a record's groups in channel order)."""
        ex, origin = self.ex, self.origin_s
        log, hr = ex.log, ex.high_rate
        n_rec = len(record_groups(log.columns, _types(log), log.meta.get("kind")))
        t = _times_of(log)
        streams = [_stream(range(n_rec), self.groups[:n_rec], log.data, log.n_records,
                           log_times_ns(t, origin) if t is not None else list(range(log.n_records)), 0)]
        k = n_rec
        if ex.events is not None:
            ev = _events_columns(ex.events)
            streams.append(_stream([k], [self.groups[k]], ev, len(ex.events), log_times_ns(ev["t_s"], origin), 1))
            k += 1
        if hr is not None:
            ht = _times_of(hr)
            streams.append(_stream([k], [self.groups[k]], hr.data, hr.n_records,
                                   log_times_ns(ht, origin) if ht is not None else list(range(hr.n_records)), 2))
        for ts, _, rec, _, gi, msg in heapq.merge(*streams):
            yield ts, gi, rec, msg


def _times_of(log: LogData) -> np.ndarray | None:
    t = log.data.get("t_s")
    return t if t is not None and t.dtype.kind in "if" else None


def plan(ex: Export) -> Plan:
    """The channels (the record's groups, then ``/events`` and ``/bench/high_rate`` when ``ex`` has
    them) and the log-time origin of an export."""
    log = ex.log
    groups = record_groups(log.columns, _types(log), log.meta.get("kind"))
    ev_t = None
    if ex.events is not None:
        groups.append(events_group())
        ev_t = np.asarray(_events_columns(ex.events)["t_s"], dtype=np.float64)
    if ex.high_rate is not None:
        groups.append(high_rate_group(ex.high_rate.columns, _types(ex.high_rate)))
    hr_t = _times_of(ex.high_rate) if ex.high_rate is not None else None
    return Plan(ex, groups, log_time_origin_s(_times_of(log), ev_t, hr_t))


def write_mcap(ex: Export, out: str | os.PathLike) -> dict:
    """Write ``ex`` as MCAP at ``out`` (JSON channels with JSON schemas, the meta as metadata
    ``rwdither``, messages in log-time order); -> counts (messages per topic)."""
    from mcap.writer import CompressionType, Writer

    pl = plan(ex)
    counts = {g.topic: 0 for g in pl.groups}

    def write(f: Any) -> None:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="rwdither export")
        w.add_metadata(META_NAME, _meta_strings(ex, pl.origin_s, pl.groups))
        ids = []
        for g in pl.groups:
            sid = w.register_schema(g.schema_name, "jsonschema", json.dumps(g.schema()).encode())
            ids.append(w.register_channel(g.topic, "json", sid, {"columns": json.dumps(list(g.columns))}))
        topics = [g.topic for g in pl.groups]
        for ts, gi, rec, msg in pl.messages():
            w.add_message(ids[gi], ts, msg, ts, rec & 0xFFFFFFFF)
            counts[topics[gi]] += 1
        w.finish()

    _atomic(Path(out), write)
    return counts


@dataclass
class McapLog:
    """What :func:`read_mcap` reads back: the meta, the record's columns in the log's order, the events
    and the high-rate stream (None when the file has none), and every topic's fields."""

    meta: dict
    columns: list[str]
    data: dict[str, np.ndarray]
    events: list[tuple] | None
    high_rate: dict[str, np.ndarray] | None
    topics: dict[str, dict[str, np.ndarray]]
    metadata: dict[str, str]
    log_times_ns: dict[str, list[int]]


def _column_array(vals: list, t: str) -> np.ndarray:
    if t == "integer":
        return np.array(vals, dtype=np.int64)
    if t == "number":
        return np.array([math.nan if v is None else v for v in vals], dtype=np.float64)
    return np.array(vals, dtype=object)


def read_mcap(path: str | os.PathLike) -> McapLog:
    """An MCAP file :func:`write_mcap` wrote, read back with the ``mcap`` reader (each field typed by its
    channel's JSON schema; ``null`` in a number field is NaN)."""
    from mcap.reader import make_reader

    raw: dict[str, list[dict]] = {}
    schemas: dict[str, dict] = {}
    times: dict[str, list[int]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        metadata = next((dict(m.metadata) for m in reader.iter_metadata() if m.name == META_NAME), {})
        for sch, ch, msg in reader.iter_messages(log_time_order=False):
            raw.setdefault(ch.topic, []).append(json.loads(msg.data))
            times.setdefault(ch.topic, []).append(msg.log_time)
            if ch.topic not in schemas and sch is not None:
                schemas[ch.topic] = json.loads(sch.data)
        summary = reader.get_summary()
        if summary is not None:                    # channels with no message still have their schema
            for ch in summary.channels.values():
                sch = summary.schemas.get(ch.schema_id)
                if ch.topic not in schemas and sch is not None:
                    schemas[ch.topic] = json.loads(sch.data)
                    raw.setdefault(ch.topic, [])
    topics: dict[str, dict[str, np.ndarray]] = {}
    for topic, props in ((tp, s.get("properties", {})) for tp, s in schemas.items()):
        msgs = raw.get(topic, [])
        topics[topic] = {fname: _column_array([m[fname] for m in msgs], p.get("type", "number"))
                         for fname, p in props.items()}
    meta = json.loads(metadata.get("meta", "{}"))
    columns = json.loads(metadata.get("columns", "[]"))
    data: dict[str, np.ndarray] = {}
    for topic, fields in topics.items():
        if topic in ("/events", "/bench/high_rate") and topic != _single_topic(meta):
            continue
        wi = topic.rpartition("/")[2] if topic.startswith("/wheel/") else None
        for fname, a in fields.items():
            col = fname if wi is None or fname in ("cycle", "t_s") else f"{fname}_{wi}"
            if col not in data:
                data[col] = a
    events = None
    if "/events" in topics and _single_topic(meta) != "/events":
        e = topics["/events"]
        events = [(int(c), float(t), int(i), str(n), int(s), str(x))
                  for c, t, i, n, s, x in zip(*(e[c].tolist() for c in EVENTS_HEADER), strict=True)]
    high_rate = topics.get("/bench/high_rate") if _single_topic(meta) != "/bench/high_rate" else None
    return McapLog(meta, columns, {c: data[c] for c in columns if c in data}, events, high_rate, topics,
                   metadata, times)


def _single_topic(meta: dict) -> str | None:
    return "/bench/high_rate" if meta.get("kind") == HIGH_RATE_KIND else None


# ------------------------------------------------------------------------------------------------
# Parquet
# ------------------------------------------------------------------------------------------------
def parquet_paths(out: str | os.PathLike) -> dict[str, Path]:
    """The files of a Parquet export at ``out``: the record, its events and its high-rate stream
    (``run.parquet`` -> ``run.events.parquet``, ``run.hr.parquet``)."""
    p = Path(out)
    stem = p.name[:-len(".parquet")] if p.name.lower().endswith(".parquet") else p.name
    return {"log": p, "events": p.with_name(stem + ".events.parquet"), "high_rate": p.with_name(stem + ".hr.parquet")}


def _arrow_table(columns: Sequence[str], data: Mapping[str, Any], types: Mapping[str, str],
                 schema_meta: Mapping[str, str], units: Callable[[str], tuple[str, str]] = unit_of) -> Any:
    import pyarrow as pa
    arrow = {"integer": pa.int64(), "number": pa.float64(), "string": pa.string()}
    fields, arrays = [], []
    for c in columns:
        unit, doc = units(c)
        t = arrow[types[c]]
        vals = data[c]
        arrays.append(pa.array(vals.tolist() if isinstance(vals, np.ndarray) and t == pa.string() else vals, type=t,
                               from_pandas=False))
        fields.append(pa.field(c, t, nullable=False, metadata={"unit": unit, "description": doc}))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=dict(schema_meta)))


def _parquet_meta(meta: dict, columns: Sequence[str], units: Callable[[str], tuple[str, str]] = unit_of) -> dict:
    return {f"{META_NAME}.meta": json.dumps(meta, separators=(",", ":"), allow_nan=False, default=str),
            f"{META_NAME}.config": json.dumps(meta.get("config", {}), separators=(",", ":"), default=str),
            f"{META_NAME}.code_version": str(meta.get("code_version", "")),
            f"{META_NAME}.units": json.dumps({c: units(c)[0] for c in columns})}


def write_parquet(ex: Export, out: str | os.PathLike) -> dict[str, str]:
    """Write ``ex`` as Parquet at ``out`` (and its events and high-rate stream beside it); -> the paths."""
    import pyarrow.parquet as pq

    paths = parquet_paths(out)
    log = ex.log
    written = {}
    table = _arrow_table(log.columns, log.data, _types(log), _parquet_meta(log.meta, log.columns))
    _atomic(paths["log"], lambda f: pq.write_table(table, f))
    written["log"] = str(paths["log"])
    if ex.events is not None:
        ev = _events_columns(ex.events)
        ev_units = (lambda c: _EVENT_DOCS[c])                                     # noqa: E731
        et = _arrow_table(EVENTS_HEADER, ev, _EVENT_TYPES, _parquet_meta(log.meta, EVENTS_HEADER, ev_units), ev_units)
        _atomic(paths["events"], lambda f: pq.write_table(et, f))
        written["events"] = str(paths["events"])
    if ex.high_rate is not None:
        hr = ex.high_rate
        ht = _arrow_table(hr.columns, hr.data, _types(hr), _parquet_meta(hr.meta, hr.columns))
        _atomic(paths["high_rate"], lambda f: pq.write_table(ht, f))
        written["high_rate"] = str(paths["high_rate"])
    return written


def read_parquet(path: str | os.PathLike) -> tuple[dict, list[str], dict[str, np.ndarray]]:
    """A Parquet file :func:`write_parquet` wrote -> (meta, columns, column arrays: int64, float64 or str)."""
    import pyarrow.parquet as pq
    t = pq.read_table(path)
    md = t.schema.metadata or {}
    meta = json.loads(md.get(f"{META_NAME}.meta".encode(), b"{}"))
    data = {}
    for name in t.column_names:
        col = t.column(name)
        data[name] = (np.array(col.to_pylist(), dtype=object) if str(col.type) == "string"
                      else col.to_numpy())
    return meta, list(t.column_names), data


# ------------------------------------------------------------------------------------------------
def default_output(log_path: str | os.PathLike, fmt: str) -> Path:
    """Beside the log with the format's suffix: ``run.log.csv`` -> ``run.mcap`` / ``run.parquet``."""
    return sidecar_path(log_path, SUFFIX[fmt])


def outputs_of(out: str | os.PathLike, fmt: str, ex: Export) -> list[Path]:
    """Every file an export of ``ex`` in ``fmt`` at ``out`` writes."""
    if fmt == "mcap":
        return [Path(out)]
    p = parquet_paths(out)
    return [p["log"]] + ([p["events"]] if ex.events is not None else []) + \
        ([p["high_rate"]] if ex.high_rate is not None else [])


def export(ex: Export, fmt: str, out: str | os.PathLike) -> dict:
    """Write ``ex`` in ``fmt`` (``mcap`` or ``parquet``) at ``out``; -> a summary (files, counts)."""
    if fmt == "mcap":
        return {"files": [str(out)], "messages": write_mcap(ex, out)}
    if fmt == "parquet":
        files = write_parquet(ex, out)
        return {"files": list(files.values()), "rows": {
            "log": ex.log.n_records, **({"events": len(ex.events or ())} if ex.events is not None else {}),
            **({"high_rate": ex.high_rate.n_records} if ex.high_rate is not None else {})}}
    raise ValueError(f"export format {fmt!r}: one of {', '.join(FORMATS)}")


__all__ = ["FORMATS", "Export", "Group", "McapLog", "Plan", "plan", "load", "export", "write_mcap", "read_mcap",
           "write_parquet", "read_parquet", "parquet_paths", "default_output", "outputs_of", "record_groups",
           "live_record_groups", "events_group", "high_rate_group", "encode_rows", "message_template",
           "log_times_ns", "log_time_origin_s", "unit_of"]
