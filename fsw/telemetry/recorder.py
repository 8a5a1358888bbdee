"""Telemetry sinks: a cycle's ``CycleRecord`` (inputs, outputs, the rate group's timing, the cycle's
events) -> one record of the channel dictionary.

``record_row(inputs, outputs, n, slips, lag_s)`` gives the values of ``channels.record_columns(n)`` in order (a
tuple: cheaper than a dict, and the log writer takes it as is); ``record_dict`` the same as a mapping
for tools that index by column name. Sinks (``fsw.loop.Sink``) see every cycle of the loop; with no
sink nothing is recorded and nothing is built.

- ``LogSink``: streams rows to a ``TelemetryLogWriter``, the cycle's events to an
  ``EventLogWriter`` beside it (``<log>.events.csv``) and, every few thousand records, the flight
  state to a ``CheckpointWriter`` (``<log>.checkpoints.jsonl``);
- ``ColumnSink``: keeps chosen columns as lists (a replay's comparison, metrics);
- ``RecordSink``: keeps whole records as dicts (tests, small runs);
- ``OutputSink``: keeps only the output channels, one flat tuple a cycle (``output_row``), and
  the events (what a replay compares).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rwdither.fsw.health.validator import as_finite_float, as_int
from rwdither.fsw.interfaces import CycleInputs, CycleOutputs, CycleRecord, SampleStatus
from rwdither.fsw.telemetry.channels import ABSENT_ATTITUDE, ABSENT_TACH, ABSENT_TORQUE, WHEEL_STATUS, record_columns

_OK = SampleStatus.OK
_ERROR = int(SampleStatus.ERROR)
_I64_MIN, _I64_MAX = -(1 << 63), (1 << 63) - 1


# --- finite placeholders for inputs a log cannot hold (channels: "never NaN, so a log always parses")
def _f(v, placeholder: float):
    """A float column's value: ``v`` when it is a finite number, else ``placeholder``."""
    if type(v) is int:
        return v if -1e300 < v < 1e300 else placeholder
    x = as_finite_float(v)
    return placeholder if x is None else x


def _i(v, placeholder: int) -> int:
    """An integer column's value: ``v`` when it is an integer within 64 bits, else ``placeholder``."""
    x = v if type(v) is int else as_int(v)
    return x if x is not None and _I64_MIN <= x <= _I64_MAX else placeholder


def _attitude_row(att) -> tuple:
    """An attitude sample with a value the log cannot hold: placeholders, and status ERROR (rejected)."""
    q, w = att.q_bl, att.rate_rad_s
    try:
        qs = tuple(q[k] for k in range(4))
        ws = tuple(w[k] for k in range(3))
    except (TypeError, IndexError, KeyError):
        return ABSENT_ATTITUDE[:2] + (_ERROR,) + ABSENT_ATTITUDE[3:]
    vals = (_f(att.t_s, -1.0),) + tuple(_f(x, 0.0) for x in qs + ws)
    seq = _i(att.seq, -1)
    status = _i(att.status, _ERROR)
    if vals != (att.t_s,) + qs + ws or seq != att.seq or type(att.seq) is bool:
        status = _ERROR
    return (vals[0], seq, status) + vals[1:]


def _torque_row(tq) -> tuple:
    t, seq, v, st = tq.t_s, tq.seq, tq.torque_nm, tq.status
    if type(t) is float and type(v) is float and t - t == 0.0 and v - v == 0.0 and type(seq) is int \
            and _I64_MIN <= seq <= _I64_MAX:
        return (t, seq, v, st if type(st) is int and _I64_MIN <= st <= _I64_MAX else _i(st, _ERROR))
    r = (_f(t, -1.0), _i(seq, -1), _f(v, 0.0), _i(st, _ERROR))
    if r[0] != t or r[1] != seq or r[2] != v or type(seq) is bool:
        r = r[:3] + (_ERROR,)                 # a value replaced: the sample is logged as rejected
    return r


def _tach_row(s) -> tuple:
    t, c, sg, q, st = s
    if type(t) is float and t - t == 0.0 and type(c) is int and type(sg) is int and type(q) is int \
            and _I64_MIN <= c <= _I64_MAX and _I64_MIN <= q <= _I64_MAX and _I64_MIN <= sg <= _I64_MAX:
        return (t, c, sg, q, 0 if st is _OK else _i(st, _ERROR))
    # the validator rejected it (verdict column); the values the log cannot hold become placeholders
    return (_f(t, -1.0), _i(c, -1), _i(sg, -1), _i(q, -1), _i(st, _ERROR))


def record_row(inp: CycleInputs, out: CycleOutputs, n_wheels: int, slips: Any = 0, lag: Any = 0.0) -> tuple:
    """The record of one cycle, in ``record_columns(n_wheels)`` order (``slips``, ``lag``: the rate
    group's timing of the cycle, ``CycleRecord.slips`` / ``lag_s``).

    Inputs the log cannot hold (NaN, infinities, numbers beyond 64 bits, non-numbers) are logged as
    finite placeholders: time -1, value 0, counts/sign/seq -1; an attitude or torque sample with such
    a value is logged with status ERROR (rejected), a tach sample's rejection is in ``tach_verdict``.
    Valid inputs are logged as given."""
    att = inp.att
    if att is not None:
        q, w = att.q_bl, att.rate_rad_s
        st = att.status
        try:
            x = att.t_s + q[0] + q[1] + q[2] + q[3] + w[0] + w[1] + w[2]
            plain = type(x) is float and x - x == 0.0 and type(att.seq) is int and \
                _I64_MIN <= att.seq <= _I64_MAX and type(st) in (int, SampleStatus) and _I64_MIN <= st <= _I64_MAX \
                and len(q) == 4 and len(w) == 3
        except (TypeError, OverflowError, IndexError, KeyError):
            plain = False
        a = (att.t_s, att.seq, int(st), q[0], q[1], q[2], q[3], w[0], w[1], w[2]) if plain else _attitude_row(att)
    else:
        a = ABSENT_ATTITUDE
    tq = inp.torque
    tqr = _torque_row(tq) if tq is not None else ABSENT_TORQUE
    t = inp.t_s
    if not (type(t) is float and t - t == 0.0):
        t = _f(t, -1.0)
    lag = float(lag) if type(lag) is float and lag - lag == 0.0 else _f(lag, 0.0)
    if type(slips) is not int or not (_I64_MIN <= slips <= _I64_MAX):
        slips = _i(slips, 0)
    row = (out.cycle, t, out.mode, slips, lag) + a + out.att_err_rad + tqr + \
        (out.tach_rejects, out.clamps, out.events)
    tachs, faults, wheels = inp.tachs or (), inp.drive_faults, out.wheels
    nt = len(tachs)
    nf = len(faults) if faults else 0
    for i in range(n_wheels):
        s = tachs[i] if i < nt else None
        ts = _tach_row(s) if s is not None else ABSENT_TACH
        row += ts + ((1 if (i < nf and faults[i]) else 0),) + wheels[i]
    return row


def output_row(out: CycleOutputs) -> tuple:
    """The values of ``channels.output_columns(n)`` for one cycle, in order (vehicle outputs, then
    each wheel's ``WheelStatus``); the same values ``record_row`` puts in those columns."""
    row = (out.mode,) + out.att_err_rad + (out.tach_rejects, out.clamps)
    for w in out.wheels:
        row += w
    return row


def record_dict(inp: CycleInputs, out: CycleOutputs, n_wheels: int, columns: Sequence[str] | None = None,
                slips: int = 0, lag: float = 0.0) -> dict:
    """The record of one cycle as ``{column: value}``."""
    return dict(zip(columns or record_columns(n_wheels), record_row(inp, out, n_wheels, slips, lag), strict=False))


def cycle_row(rec: CycleRecord, n_wheels: int) -> tuple:
    """``record_row`` of a loop's ``CycleRecord``."""
    return record_row(rec.inputs, rec.outputs, n_wheels, rec.slips, rec.lag_s)


class _KeepingSink:
    """Keeps every cycle's record (as ``_keep`` makes it) and, optionally, every event it drained."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        self.n = n_wheels
        self.columns = record_columns(n_wheels)
        self.events: list = []              # event tuples (t_s, id, name, severity, text)
        self.cycle_events: list = []        # (cycle, event tuple) pairs, in emission order
        self._events = events

    def _keep(self, rec: CycleRecord) -> None:
        raise NotImplementedError

    def on_cycle(self, rec: CycleRecord) -> None:
        self._keep(rec)
        evs = rec.events
        if self._events and evs:
            self.events += evs
            cycle = rec.outputs.cycle
            self.cycle_events += [(cycle, e) for e in evs]

    def close(self) -> None:
        pass


class RecordSink(_KeepingSink):
    """Keeps every record as a dict (``records``) and every event (``events``)."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        super().__init__(n_wheels, events)
        self.records: list[dict] = []

    def _keep(self, rec: CycleRecord) -> None:
        self.records.append(dict(zip(self.columns, cycle_row(rec, self.n), strict=False)))


class ColumnSink(_KeepingSink):
    """Keeps whole rows (tuples) and turns chosen columns into lists on demand."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        super().__init__(n_wheels, events)
        self.rows: list[tuple] = []

    def _keep(self, rec: CycleRecord) -> None:
        self.rows.append(cycle_row(rec, self.n))

    def column_lists(self, names: Sequence[str]) -> dict[str, list]:
        idx = {c: k for k, c in enumerate(self.columns)}
        cols = list(zip(*self.rows, strict=False)) if self.rows else [()] * len(self.columns)
        return {c: list(cols[idx[c]]) for c in names}

    def records(self) -> list[dict]:
        return [dict(zip(self.columns, r, strict=False)) for r in self.rows]


class OutputSink(_KeepingSink):
    """Keeps each cycle's outputs as one flat tuple (``output_row``, in ``output_columns`` order)
    and the events (a replay in pieces puts the rows into one float64 array)."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        super().__init__(n_wheels, events)
        self.rows: list[tuple] = []

    def _keep(self, rec: CycleRecord) -> None:
        self.rows.append(output_row(rec.outputs))


class LogSink:
    """Streams every record to a telemetry log, every event to the event log beside it and a
    checkpoint of the flight state every ``checkpoint_writer.every`` records."""

    def __init__(self, writer: Any, n_wheels: int, event_writer: Any = None, keep: bool = False,
                 checkpoint_writer: Any = None) -> None:
        self.writer = writer
        self.event_writer = event_writer
        self.checkpoint_writer = checkpoint_writer
        self.n = n_wheels
        self.keep = keep
        self.records: list[dict] = []
        self.columns = record_columns(n_wheels)

    def on_cycle(self, rec: CycleRecord) -> None:
        row = cycle_row(rec, self.n)
        self.writer.write_row(row)
        if self.keep:
            self.records.append(dict(zip(self.columns, row, strict=False)))
        if self.event_writer is not None and rec.events:
            self.event_writer.write_events(rec.outputs.cycle, list(rec.events))
        if self.checkpoint_writer is not None:
            self.checkpoint_writer.on_record(rec.state, row[1])

    def close(self) -> None:
        try:
            self.writer.close()
        finally:
            try:
                if self.event_writer is not None:
                    self.event_writer.close()
            finally:
                if self.checkpoint_writer is not None:
                    self.checkpoint_writer.close()


class CycleSink(_KeepingSink):
    """Keeps each cycle's record as it is (no row is built while the loop runs);
    ``column_lists`` reads output channels straight from the outputs, ``rows`` builds whole records
    on first use. What a replay keeps: its comparison reads only outputs."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        super().__init__(n_wheels, events)
        self.cycles: list[CycleRecord] = []
        self._rows: list[tuple] | None = None

    def _keep(self, rec: CycleRecord) -> None:
        self.cycles.append(rec)

    @property
    def rows(self) -> list[tuple]:
        if self._rows is None or len(self._rows) != len(self.cycles):
            n = self.n
            self._rows = [cycle_row(r, n) for r in self.cycles]
        return self._rows

    def column_lists(self, names: Sequence[str]) -> dict[str, list]:
        outs = [r.outputs for r in self.cycles]
        have: dict[str, Any] = {}
        if not outs:
            return {c: [] for c in names}
        status_names = set(WHEEL_STATUS)
        wanted = set(names)
        if wanted & {"mode", "att_err_x_rad", "att_err_y_rad", "att_err_z_rad", "tach_rejects", "clamps",
                     "events", "cycle"}:
            cols = list(zip(*[(o.mode, *o.att_err_rad, o.tach_rejects, o.clamps, o.events, o.cycle) for o in outs],
                             strict=False))
            for c, v in zip(("mode", "att_err_x_rad", "att_err_y_rad", "att_err_z_rad", "tach_rejects", "clamps",
                             "events", "cycle"), cols, strict=False):
                have[c] = v
        for i in range(self.n):
            if any(c.rpartition("_")[0] in status_names and c.endswith(f"_{i}") for c in wanted):
                for c, v in zip(WHEEL_STATUS, zip(*[o.wheels[i] for o in outs], strict=False), strict=False):
                    have[f"{c}_{i}"] = v
        missing = [c for c in names if c not in have]
        if missing:
            cidx = {c: k for k, c in enumerate(self.columns)}
            rows = self.rows
            for c in missing:
                k = cidx[c]
                have[c] = [r[k] for r in rows]
        return {c: list(have[c]) for c in names}

    def records(self) -> list[dict]:
        return [dict(zip(self.columns, r, strict=False)) for r in self.rows]
