"""Telemetry sinks: a cycle's ``CycleInputs`` + ``CycleOutputs`` -> one record of the channel dictionary.

``record_row(inputs, outputs, n)`` gives the values of ``channels.record_columns(n)`` in order (a
tuple: cheaper than a dict, and the log writer takes it as is); ``record_dict`` the same as a mapping
for tools that index by column name. Sinks (``fsw.loop.Sink``) see every cycle of the loop; with no
sink nothing is recorded and nothing is built.

- ``LogSink``: streams rows to a ``TelemetryLogWriter`` and the drained events to an
  ``EventLogWriter`` beside it (``<log>.events.csv``);
- ``ColumnSink``: keeps chosen columns as lists (a replay's comparison, metrics);
- ``RecordSink``: keeps whole records as dicts (tests, small runs).
"""
from __future__ import annotations

from typing import Any, Sequence

from rwdither.fsw.interfaces import CycleInputs, CycleOutputs, SampleStatus
from rwdither.fsw.telemetry.channels import ABSENT_ATTITUDE, ABSENT_TACH, ABSENT_TORQUE, WHEEL_STATUS, record_columns

_OK = SampleStatus.OK


def record_row(inp: CycleInputs, out: CycleOutputs, n_wheels: int) -> tuple:
    """The record of one cycle, in ``record_columns(n_wheels)`` order."""
    att = inp.att
    if att is not None:
        q, w = att.q_bl, att.rate_rad_s
        a = (att.t_s, att.seq, int(att.status), q[0], q[1], q[2], q[3], w[0], w[1], w[2])
    else:
        a = ABSENT_ATTITUDE
    tq = inp.torque
    tqr = (tq.t_s, tq.seq, tq.torque_nm, int(tq.status)) if tq is not None else ABSENT_TORQUE
    row = (out.cycle, inp.t_s, out.mode, inp.slips, float(inp.lag_s)) + a + out.att_err_rad + tqr + \
        (out.tach_rejects, out.clamps, out.events)
    tachs, faults, wheels = inp.tachs, inp.drive_faults, out.wheels
    nt = len(tachs)
    nf = len(faults) if faults else 0
    for i in range(n_wheels):
        s = tachs[i] if i < nt else None
        if s is not None:
            ts = (s.t_s, s.counts, s.sign, s.seq, 0 if s.status is _OK else int(s.status))
        else:
            ts = ABSENT_TACH
        row += ts + ((1 if (i < nf and faults[i]) else 0),) + wheels[i]
    return row


def record_dict(inp: CycleInputs, out: CycleOutputs, n_wheels: int, columns: Sequence[str] | None = None) -> dict:
    """The record of one cycle as ``{column: value}``."""
    return dict(zip(columns or record_columns(n_wheels), record_row(inp, out, n_wheels)))


class _KeepingSink:
    """Keeps every cycle's record (as ``_keep`` makes it) and, optionally, every event it drained."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        self.n = n_wheels
        self.columns = record_columns(n_wheels)
        self.events: list = []              # event tuples (t_s, id, name, severity, text)
        self.cycle_events: list = []        # (cycle, event tuple) pairs, in emission order
        self._events = events

    def _keep(self, row: tuple) -> None:
        raise NotImplementedError

    def on_cycle(self, fsw: Any, inp: CycleInputs, out: CycleOutputs) -> None:
        self._keep(record_row(inp, out, self.n))
        if self._events:
            evs = fsw.events.drain()
            if evs:
                self.events += evs
                self.cycle_events += [(out.cycle, e) for e in evs]

    def close(self) -> None:
        pass


class RecordSink(_KeepingSink):
    """Keeps every record as a dict (``records``) and every event (``events``)."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        super().__init__(n_wheels, events)
        self.records: list[dict] = []

    def _keep(self, row: tuple) -> None:
        self.records.append(dict(zip(self.columns, row)))


class ColumnSink(_KeepingSink):
    """Keeps whole rows (tuples) and turns chosen columns into lists on demand."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        super().__init__(n_wheels, events)
        self.rows: list[tuple] = []

    def _keep(self, row: tuple) -> None:
        self.rows.append(row)

    def column_lists(self, names: Sequence[str]) -> dict[str, list]:
        idx = {c: k for k, c in enumerate(self.columns)}
        cols = list(zip(*self.rows)) if self.rows else [()] * len(self.columns)
        return {c: list(cols[idx[c]]) for c in names}

    def records(self) -> list[dict]:
        return [dict(zip(self.columns, r)) for r in self.rows]


class LogSink:
    """Streams every record to a telemetry log and every event to the event log beside it."""

    def __init__(self, writer: Any, n_wheels: int, event_writer: Any = None, keep: bool = False) -> None:
        self.writer = writer
        self.event_writer = event_writer
        self.n = n_wheels
        self.keep = keep
        self.records: list[dict] = []
        self.columns = record_columns(n_wheels)

    def on_cycle(self, fsw: Any, inp: CycleInputs, out: CycleOutputs) -> None:
        row = record_row(inp, out, self.n)
        self.writer.write_row(row)
        if self.keep:
            self.records.append(dict(zip(self.columns, row)))
        if self.event_writer is not None:
            evs = fsw.events.drain()
            if evs:
                self.event_writer.write_events(out.cycle, evs)

    def close(self) -> None:
        try:
            self.writer.close()
        finally:
            if self.event_writer is not None:
                self.event_writer.close()


class CycleSink(_KeepingSink):
    """Keeps each cycle's ``(inputs, outputs)`` as they are (no row is built while the loop runs);
    ``column_lists`` reads output channels straight from the outputs, ``rows`` builds whole records
    on first use. What a replay keeps: its comparison reads only outputs."""

    def __init__(self, n_wheels: int, events: bool = True) -> None:
        super().__init__(n_wheels, events)
        self.cycles: list[tuple] = []
        self._rows: list[tuple] | None = None

    def on_cycle(self, fsw: Any, inp: CycleInputs, out: CycleOutputs) -> None:
        self.cycles.append((inp, out))
        if self._events:
            evs = fsw.events.drain()
            if evs:
                self.events += evs
                self.cycle_events += [(out.cycle, e) for e in evs]

    @property
    def rows(self) -> list[tuple]:
        if self._rows is None or len(self._rows) != len(self.cycles):
            n = self.n
            self._rows = [record_row(i, o, n) for i, o in self.cycles]
        return self._rows

    def column_lists(self, names: Sequence[str]) -> dict[str, list]:
        outs = [o for _, o in self.cycles]
        have: dict[str, Any] = {}
        if not outs:
            return {c: [] for c in names}
        status_names = set(WHEEL_STATUS)
        wanted = set(names)
        if wanted & {"mode", "att_err_x_rad", "att_err_y_rad", "att_err_z_rad", "tach_rejects", "clamps",
                     "events", "cycle"}:
            cols = list(zip(*[(o.mode, *o.att_err_rad, o.tach_rejects, o.clamps, o.events, o.cycle) for o in outs]))
            for c, v in zip(("mode", "att_err_x_rad", "att_err_y_rad", "att_err_z_rad", "tach_rejects", "clamps",
                             "events", "cycle"), cols):
                have[c] = v
        for i in range(self.n):
            if any(c.rpartition("_")[0] in status_names and c.endswith(f"_{i}") for c in wanted):
                for c, v in zip(WHEEL_STATUS, zip(*[o.wheels[i] for o in outs])):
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
        return [dict(zip(self.columns, r)) for r in self.rows]
