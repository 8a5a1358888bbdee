"""Replay backends: logged inputs served back to the flight code as HAL samples (REQ RPL-001..006).

The telemetry record is the replay format (``fsw.app.record_columns``): each record holds, next to
what the flight code computed, exactly the inputs it was given in that cycle. ``ReplayBackend``
serves those inputs, cycle by cycle, as the same HAL messages a real or simulated backend
publishes (``TachSample``, ``AttitudeSample``, ``TorqueSample``), runs a ``SimClock`` at the
logged cycle times, and captures the ``WheelCommand`` objects the flight code writes, so a fresh
``FlightSoftware`` fed from it recomputes the logged outputs bit for bit (REQ RPL-002).

Input columns per cycle ``k`` (``i`` = wheel index):

- ``t_s``, ``slips``, ``lag_s``: cycle time, the rate group's slip count and how late the cycle
  started (given to ``FlightSoftware.step``);
- ``tach_t_s_i, tach_counts_i, tach_sign_i, tach_seq_i, tach_status_i``: one ``TachSample``; a
  logged missing sample (status TIMEOUT, counts -1, seq -1: what the flight code logs for ``None``)
  is served as ``None`` (REQ RPL-003);
- ``att_t_s, att_seq, att_status, q_x..q_w, rate_x_rad_s..rate_z_rad_s``: one ``AttitudeSample``;
  the logged absence (status TIMEOUT, seq -1, t -1) is served as ``None``;
- ``torque_sensor_t_s, torque_sensor_seq, torque_sensor_nm, torque_sensor_status``: one
  ``TorqueSample``; status TIMEOUT is served as ``None``;
- ``request_nm_i`` only for logs whose meta says ``"attitude": false`` (torque-profile runs: the
  request came from outside the flight code);
- optional ``drive_fault_i`` (text or int; empty / ``0`` = healthy): a backend supervision verdict.

Every value is served as the Python ``int``/``float`` parsed from the log; the log format's
``repr`` floats round-trip exactly, so the served samples are bit-identical to the original ones.

``CsvTachReplay`` turns a plain tach CSV (``ground.logs.read_tach_csv``) into one wheel's
``TachSample`` stream; ``CanLogBackend`` serves a raw CAN log sent onto a python-can ``virtual``
bus by ``ground.can_logs.CanLogPlayer``, frame by frame on the logged timeline, and decoded there
by a ``drivers.can_decoder.ListenOnlyCanWheel`` (``harness.replay``).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from itertools import repeat
from typing import Any

import numpy as np
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import (
    AttitudeSample,
    CycleInputs,
    CycleOutputs,
    SampleStatus,
    TachFormat,
    TachSample,
    TorqueSample,
    WheelCommand,
)
from rwdither.fsw.telemetry.channels import ATTITUDE_COLUMNS as ATT_COLUMNS
from rwdither.fsw.telemetry.channels import input_columns
from rwdither.fsw.telemetry.channels import wheel_column as W
from rwdither.ground.can_logs import CanLogPlayer
from rwdither.ground.logs import LogData, ReplayError

log = logging.getLogger(__name__)

HEADER_LINES = 3     # magic, meta, column header: record k is on line k + 4

_STATUS_VALUES = frozenset(int(s) for s in SampleStatus)
_STATUS_BY_VALUE = {int(s): s for s in SampleStatus}
_tn = tuple.__new__          # a NamedTuple from a tuple of all its fields, made in C (no generated __new__)


def where(path: Any, k: int) -> str:
    """``"<path>: record k (line n)"`` for record index ``k`` (0-based) of a telemetry log."""
    return f"{path}: record {k} (line {k + HEADER_LINES + 1})"


def wheel_count(log_data: LogData) -> int:
    """Number of wheels in a telemetry log: the consecutive ``tach_t_s_<i>`` columns from 0."""
    n = 0
    while W("tach_t_s", n) in log_data.data:
        n += 1
    return n


def _check_int(log_data: LogData, name: str) -> np.ndarray:
    """An integer column, checked (a non-integer value raises naming its record) -> its array."""
    a = log_data.data[name]
    if a.dtype.kind == "i":
        return a
    if a.dtype.kind != "f":
        raise ReplayError(f"{where(log_data.path, 0)}: column {name!r} must be numeric")
    # -2**63 <= a < 2**63 (float(INT64_MAX) is 2**63): a value beyond int64 would wrap in the cast
    bad = ~((a == np.round(a)) & (a >= -2.0 ** 63) & (a < 2.0 ** 63))
    if bad.any():
        k = int(np.argmax(bad))
        raise ReplayError(f"{where(log_data.path, k)}: column {name!r} must hold integers of int64, "
                          f"got {a[k].item()!r}")
    return a


def _int_list(log_data: LogData, name: str) -> list[int]:
    """An integer column as Python ints (checked as by ``_check_int``)."""
    return _check_int(log_data, name).astype(np.int64).tolist()


def _float_list(log_data: LogData, name: str) -> list[float]:
    a = log_data.data[name]
    if a.dtype.kind not in "if":
        raise ReplayError(f"{where(log_data.path, 0)}: column {name!r} must be numeric")
    out = a.astype(np.float64)
    bad = ~np.isfinite(out)
    if bad.any():    # read_log refuses these already; a LogData built elsewhere may not
        k = int(np.argmax(bad))
        raise ReplayError(f"{where(log_data.path, k)}: column {name!r}: non-finite value {out[k]!r}")
    return out.tolist()


def _check_status(path: Any, name: str, vals) -> None:
    """Every value a ``SampleStatus`` (``vals``: a list or an array of integers)."""
    a = np.asarray(vals)
    bad = ~np.isin(a, np.fromiter(_STATUS_VALUES, dtype=np.int64))
    if bad.any():
        k = int(np.argmax(bad))
        raise ReplayError(f"{where(path, k)}: column {name!r}: {int(a[k])} is not a sample status "
                          f"({', '.join(f'{int(s)}={s.name}' for s in SampleStatus)})")


def _fault_list(col: np.ndarray) -> list[str | None]:
    """A ``drive_fault_i`` column as served: ``None`` for healthy (empty or ``0``), else the text."""
    if col.dtype.kind in "iu":       # str(v) is "0" exactly for v == 0
        out = np.full(col.shape[0], None, dtype=object)
        idx = np.flatnonzero(col != 0)
        out[idx] = [str(v) for v in col[idx].tolist()]
        return out.tolist()
    return [None if (v is None or str(v) in ("", "0")) else str(v) for v in col.tolist()]


class ReplayWheel:
    """``WheelActuator`` of wheel ``i``: captures every command written (nothing is driven).

    The commands are kept as written, unclamped, because a replay compares what the flight code
    computed; a command above ``torque_limit_nm`` (the flight code's own limit) is counted in the
    backend's ``counters["over_limit"]`` and logged, since it means the limiter was bypassed.
    """

    def __init__(self, backend: ReplayBackend, i: int) -> None:
        self.backend = backend
        self.i = i
        self.commands: list[WheelCommand] = []

    def write_command(self, cmd: WheelCommand) -> None:
        lim = self.backend.torque_limit_nm
        if lim is not None and not (abs(cmd.torque_nm) + cmd.dither_amplitude_nm <= lim * (1.0 + 1e-12)):
            self.backend.counters["over_limit"] += 1
            log.error("replay wheel %d: command %.6g N-m (+ dither %.6g) above the limit %.6g N-m",
                      self.i, cmd.torque_nm, cmd.dither_amplitude_nm, lim)
        self.commands.append(cmd)
        self.backend.counters["commands"] += 1


class ReplayBackend:
    """Serves a telemetry log's inputs cycle by cycle on a ``SimClock`` (REQ RPL-001).

    ``ReplayBackend(log, n_wheels)`` validates the inputs up front (columns present, integer
    columns integral, statuses known, ``cycle`` column consecutive from its first value, times
    finite and strictly increasing) and raises ``ReplayError`` naming the record and line of the
    first problem. ``request_inputs=True`` also serves ``request_nm_i`` (torque-profile logs).

    It is a ``fsw.loop.Backend`` (``sample`` serves the next logged cycle, ``apply`` captures the
    commands, ``done`` after the last record); stand-alone, ``next_inputs()`` (or ``advance()``)
    steps through the records and ``write(cmds)`` / ``wheels[i].write_command`` capture commands.
    ``clock`` (a ``SimClock`` started at the first logged time) reads the current cycle's time.

    ``counters``: ``cycles`` served, ``commands`` captured, ``tach_missing`` / ``att_missing`` /
    ``torque_missing`` (logged absences served as ``None``), ``over_limit`` (see ``ReplayWheel``).
    """

    def __init__(self, log_data: LogData, n_wheels: int, *, request_inputs: bool = False,
                 torque_limit_nm: float | None = None, clock: SimClock | None = None) -> None:
        self.log = log_data
        self.path = log_data.path
        self.n = int(n_wheels)
        if self.n < 1:
            raise ReplayError(f"{self.path}: n_wheels must be >= 1, got {n_wheels}")
        need = input_columns(self.n, request_inputs)
        missing = [c for c in need if c not in log_data.data]
        if missing:
            raise ReplayError(f"{self.path}: not a replayable telemetry log for {self.n} wheel(s): "
                              f"missing column(s) {', '.join(missing)}")
        self.n_cycles = int(log_data.n_records)
        if self.n_cycles < 1:
            raise ReplayError(f"{self.path}: the log holds no records")
        self.torque_limit_nm = torque_limit_nm
        self.request_inputs = request_inputs
        L = log_data
        self._t = _float_list(L, "t_s")
        t = L.data["t_s"].astype(np.float64)
        d = np.diff(t)
        if (d <= 0).any():
            k = int(np.argmax(d <= 0)) + 1
            raise ReplayError(f"{where(self.path, k)}: t_s not increasing ({self._t[k]!r} after "
                              f"{self._t[k - 1]!r})")
        if "cycle" in L.data:
            _check_int(L, "cycle")                      # integral (raises naming the record)
            cyc = L.data["cycle"].astype(np.int64)
            exp = np.arange(cyc[0], cyc[0] + len(cyc))
            bad = cyc != exp
            if bad.any():
                k = int(np.argmax(bad))
                raise ReplayError(f"{where(self.path, k)}: cycle {int(cyc[k])} where {int(exp[k])} was "
                                  f"expected (records missing, duplicated or reordered)")
        self._slips = _int_list(L, "slips")
        self._lag = _float_list(L, "lag_s")
        self._att_ints = {c: _int_list(L, c) for c in ("att_seq", "att_status")}
        _check_status(self.path, "att_status", L.data["att_status"])     # vectorized, on the array
        self._att_f = {c: _float_list(L, c) for c in ATT_COLUMNS if c not in ("att_seq", "att_status")}
        self._tq_ints = {c: _int_list(L, c) for c in ("torque_sensor_seq", "torque_sensor_status")}
        _check_status(self.path, "torque_sensor_status", L.data["torque_sensor_status"])
        self._tq_f = {c: _float_list(L, c) for c in ("torque_sensor_t_s", "torque_sensor_nm")}
        self._tach: list[tuple[list, list, list, list, list]] = []
        for i in range(self.n):
            st = _int_list(L, W("tach_status", i))
            _check_status(self.path, W("tach_status", i), L.data[W("tach_status", i)])
            self._tach.append((_float_list(L, W("tach_t_s", i)), _int_list(L, W("tach_counts", i)),
                               _int_list(L, W("tach_sign", i)), _int_list(L, W("tach_seq", i)), st))
        self._req = [_float_list(L, W("request_nm", i)) for i in range(self.n)] if request_inputs else None
        self._faults: list[list[str | None]] | None = None
        if any(W("drive_fault", i) in L.data for i in range(self.n)):
            self._faults = []
            for i in range(self.n):
                col = L.data.get(W("drive_fault", i))
                self._faults.append([None] * self.n_cycles if col is None else _fault_list(col))
        self.clock = clock if clock is not None else SimClock(self._t[0])
        self.wall: Any = None        # a MonotonicClock paces cycles at the logged times (--realtime)
        self.k = -1
        self.end = self.n_cycles     # served records: up to end - 1 (``seek``)
        self.done = False
        self.counters = {"cycles": 0, "commands": 0, "tach_missing": 0, "att_missing": 0,
                         "torque_missing": 0, "over_limit": 0}
        self.wheels = [ReplayWheel(self, i) for i in range(self.n)]
        # logged absences (served as None), found once on the arrays
        timeout = int(SampleStatus.TIMEOUT)
        self._tach_absent = [np.flatnonzero((L.data[W("tach_status", i)] == timeout)
                                            & (L.data[W("tach_counts", i)] == -1)) for i in range(self.n)]
        self._att_absent = np.flatnonzero((L.data["att_status"] == timeout) & (L.data["att_seq"] == -1)
                                          & (L.data["att_t_s"] == -1.0))
        self._tq_absent = np.flatnonzero(L.data["torque_sensor_status"] == timeout)
        self._chunk: list = []
        self._chunk0 = 0

    # -- per-cycle access ----------------------------------------------------------------------
    @property
    def times_s(self) -> list[float]:
        """Logged cycle times (s), as served."""
        return self._t

    def seek(self, first: int, end: int | None = None) -> None:
        """Serve records ``first .. end - 1`` next (default ``end``: the last record), with the
        counters at zero: one piece of a replay that starts from a checkpoint (``harness.replay``)."""
        end = self.n_cycles if end is None else int(end)
        if not 0 <= first < end <= self.n_cycles:
            raise ValueError(f"{self.path}: records {first}..{end - 1} are not within 0..{self.n_cycles - 1}")
        self.k = first - 1
        self.end = end
        self.done = False
        self._chunk, self._chunk0 = [], 0
        self.clock = SimClock(self._t[first])
        self.counters = dict.fromkeys(self.counters, 0)
        for w in self.wheels:
            w.commands = []

    def next_inputs(self) -> CycleInputs:
        """Step to the next logged cycle (the clock jumps to its time) and return its inputs."""
        if self.k + 1 >= self.end:
            raise IndexError(f"{self.path}: replay past the last record ({self.end} cycles)")
        self.k += 1
        k = self.k
        j = k - self._chunk0
        if not 0 <= j < len(self._chunk):
            self._build_chunk(k)
            j = 0
        self.clock.sleep_until(self._t[k])
        self.counters["cycles"] += 1
        return self._chunk[j]

    _CHUNK = 4096

    def _build_chunk(self, k0: int) -> None:
        """The inputs of cycles ``k0 .. k0 + _CHUNK - 1``, built column-wise: each logged value as the
        Python int/float parsed from the log, statuses as ``SampleStatus``, a logged absence (tach:
        TIMEOUT with counts -1; attitude: TIMEOUT, seq -1, t -1; torque: TIMEOUT) as ``None``."""
        k1 = min(k0 + self._CHUNK, self.end)
        sl = slice(k0, k1)
        st_of = _STATUS_BY_VALUE.__getitem__
        wheels = []
        for i in range(self.n):
            t, c, s, q, st = self._tach[i]
            col: list = list(map(_tn, repeat(TachSample), zip(t[sl], c[sl], s[sl], q[sl], map(st_of, st[sl]), strict=False)))
            for k in self._tach_absent[i][(self._tach_absent[i] >= k0) & (self._tach_absent[i] < k1)].tolist():
                col[k - k0] = None
                self.counters["tach_missing"] += 1
            wheels.append(col)
        f, a = self._att_f, self._att_ints
        atts: list = list(map(_tn, repeat(AttitudeSample), zip(
            f["att_t_s"][sl], zip(f["q_x"][sl], f["q_y"][sl], f["q_z"][sl], f["q_w"][sl], strict=False),
            zip(f["rate_x_rad_s"][sl], f["rate_y_rad_s"][sl], f["rate_z_rad_s"][sl], strict=False),
            a["att_seq"][sl], map(st_of, a["att_status"][sl]), strict=False)))
        for k in self._att_absent[(self._att_absent >= k0) & (self._att_absent < k1)].tolist():
            atts[k - k0] = None
            self.counters["att_missing"] += 1
        tf, ti = self._tq_f, self._tq_ints
        tqs: list = list(map(_tn, repeat(TorqueSample), zip(tf["torque_sensor_t_s"][sl], tf["torque_sensor_nm"][sl],
                                                             ti["torque_sensor_seq"][sl],
                                                             map(st_of, ti["torque_sensor_status"][sl]), strict=False)))
        for k in self._tq_absent[(self._tq_absent >= k0) & (self._tq_absent < k1)].tolist():
            tqs[k - k0] = None
            self.counters["torque_missing"] += 1
        n = k1 - k0
        reqs = map(list, zip(*[r[sl] for r in self._req], strict=False)) if self._req is not None else [None] * n
        faults = map(list, zip(*[x[sl] for x in self._faults], strict=False)) if self._faults is not None else [None] * n
        self._chunk = list(map(_tn, repeat(CycleInputs), zip(self._t[sl], map(list, zip(*wheels, strict=False)), atts,
                                                             tqs, reqs, faults, strict=False)))
        self._chunk0 = k0

    # -- the loop's backend interface (fsw.loop.Backend) -----------------------------------------
    def sample(self, i: int, t_s: float) -> CycleInputs:
        """The next logged cycle's inputs (at its logged time: the loop only paces)."""
        if self.wall is not None:
            self.wall.sleep_until(self._t[self.k + 1] - self._t[0])
        return self.next_inputs()

    def timing(self, i: int, slips: int, lag_s: float) -> tuple[int, float]:
        """The logged cycle's slips and lag (the rate group's of the logged run), not the replay's."""
        return self._slips[self.k], self._lag[self.k]

    def apply(self, i: int, out: CycleOutputs) -> None:
        self.write(out.commands)

    def advance(self, t_s: float | None = None, period_s: float | None = None) -> CycleInputs | None:
        """From the loop (after a cycle): nothing moves but the cursor; done after the last record.
        Called with no arguments (stand-alone use): the same as ``next_inputs()``."""
        if t_s is None:
            return self.next_inputs()
        if self.k + 1 >= self.end:
            self.done = True
        return None

    def write(self, cmds: Iterable[WheelCommand]) -> None:
        """Capture one cycle's commands (one per wheel, in wheel order; see ``ReplayWheel``)."""
        lim = self.torque_limit_nm
        bound = lim * (1.0 + 1e-12) if lim is not None else None
        n = 0
        for w, c in zip(self.wheels, cmds, strict=False):
            if bound is not None and not (abs(c.torque_nm) + c.dither_amplitude_nm <= bound):
                w.write_command(c)          # counted and logged there
                continue
            w.commands.append(c)
            n += 1
        self.counters["commands"] += n


# ----------------------------------------------------------------------------------------------
# plain tach CSV
# ----------------------------------------------------------------------------------------------

class CsvTachReplay:
    """One wheel's ``TachSample`` stream from a plain tach CSV (``read_tach_csv``) (REQ RPL-005).

    Row ``k`` becomes ``TachSample(t_s[k], counts[k], sign[k], seq=k, OK)``: the sample is taken at
    the cycle instant (age 0). A file with ``rate_rad_s`` instead of ``tach_counts``/``tach_sign``
    is quantized with ``fmt`` (the configured tach word, truncation and sign bit as a real tach);
    counts above ``fmt.max_counts`` are served as they are so the validator rejects them (RANGE).
    ``request_nm`` (per row, N-m) comes from an optional ``request_nm`` column, else 0.
    """

    def __init__(self, data: LogData, fmt: TachFormat) -> None:
        self.path = data.path
        self.fmt = fmt
        self.n_cycles = int(data.n_records)
        if self.n_cycles < 1:
            raise ReplayError(f"{self.path}: the tach CSV holds no samples")
        self.times_s = data["t_s"].astype(np.float64).tolist()
        if "tach_counts" in data.data:
            self.counts = _int_list(data, "tach_counts")
            self.signs = _int_list(data, "tach_sign")
            self.source = "tach_counts"
        else:
            enc = [fmt.encode(w) for w in data["rate_rad_s"].astype(np.float64).tolist()]
            self.counts = [c for c, _ in enc]
            self.signs = [s for _, s in enc]
            self.source = "rate_rad_s"
        if "request_nm" in data.data:
            self.request_nm = data["request_nm"].astype(np.float64).tolist()
        else:
            self.request_nm = [0.0] * self.n_cycles
        self.clock = SimClock(self.times_s[0])
        self.k = -1
        self.counters = {"cycles": 0}

    def next_sample(self) -> tuple[float, TachSample, float]:
        """Next row: -> (t_s, its TachSample, request_nm)."""
        if self.k + 1 >= self.n_cycles:
            raise IndexError(f"{self.path}: replay past the last sample ({self.n_cycles})")
        self.k += 1
        k = self.k
        self.clock.sleep_until(self.times_s[k])
        self.counters["cycles"] += 1
        return self.times_s[k], TachSample(self.times_s[k], self.counts[k], self.signs[k], k), self.request_nm[k]

    def read_tach(self) -> TachSample:
        k = max(self.k, 0)
        return TachSample(self.times_s[k], self.counts[k], self.signs[k], k)

    # -- the loop's backend interface (fsw.loop.Backend) -----------------------------------------
    done = False
    wall: Any = None

    def sample(self, i: int, t_s: float) -> CycleInputs:
        """Row k as one wheel's cycle: its sample and request, at the row's own time."""
        if self.wall is not None:
            self.wall.sleep_until(self.times_s[self.k + 1] - self.times_s[0])
        t, s, req = self.next_sample()
        return CycleInputs(t, [s], None, None, [req], None)

    def timing(self, i: int, slips: int, lag_s: float) -> tuple[int, float]:
        """A tach CSV has no timing of its own: none is recorded."""
        return 0, 0.0

    def apply(self, i: int, out: CycleOutputs) -> None:
        pass

    def advance(self, t_s: float, period_s: float) -> None:
        if self.k + 1 >= self.n_cycles:
            self.done = True


class CanLogBackend:
    """A raw CAN log decoded by a listen-only CAN wheel, behind the one loop (REQ RPL-006).

    Control cycle ``j`` is at ``t_j = sync_t_s[0] + j * period_s``. Before it, every frame up to
    ``half_period_s`` after ``t_j`` is sent by ``player`` and handled by ``wheel`` (so the TPDO1
    answering the SYNC at ``t_j`` is in, the next SYNC is not, as on the bench); then the cycle sees
    the wheel's ``read_tach()``, ``read_drive_torque()``, its fault and ``request(t_j)`` (0 N-m by
    default). The command goes to the wheel (which sends nothing) and is kept in ``commands``.
    ``done`` after the last SYNC's cycle, or when frames did not reach the wheel (``complete`` False).
    """

    def __init__(self, player: CanLogPlayer, wheel: Any, clock: SimClock, sync_t_s: list[float],
                 period_s: float, half_period_s: float, wait_s: float,
                 request: Callable[[float], float] | None = None) -> None:
        self.player, self.wheel, self.clock = player, wheel, clock
        self.sync_t_s, self.period_s, self.half_s, self.wait_s = sync_t_s, period_s, half_period_s, wait_s
        self.request = request
        self.n_cycles = (int(math.floor((sync_t_s[-1] - sync_t_s[0]) / period_s + 1e-9)) + 1) if sync_t_s else 0
        self.j = 0
        self.complete = True
        self.commands: list[WheelCommand] = []
        self.done = self.n_cycles == 0
        if not self.done:
            self._send_for(0)

    def t_cycle_s(self, j: int) -> float:
        return self.sync_t_s[0] + j * self.period_s

    def _send_for(self, j: int) -> None:
        n = self.player.send_until(self.t_cycle_s(j) + self.half_s)
        if not self.wheel.wait_frames(n, self.wait_s):
            self.complete = False
            self.done = True

    def sample(self, i: int, t_s: float) -> CycleInputs:
        t_j = self.t_cycle_s(self.j)
        self.clock.sleep_until(t_j)
        w = self.wheel
        fault = w.fault
        req = 0.0 if self.request is None else float(self.request(t_j))
        return CycleInputs(t_j, [w.read_tach()], None, w.read_drive_torque(), [req], [fault])

    def timing(self, i: int, slips: int, lag_s: float) -> tuple[int, float]:
        """The cycles follow the log's SYNCs, not a clock: none slips, none is late."""
        return 0, 0.0

    def apply(self, i: int, out: CycleOutputs) -> None:
        self.wheel.write_command(out.commands[0])
        self.commands.append(out.commands[0])

    def advance(self, t_s: float, period_s: float) -> None:
        self.j += 1
        if self.j >= self.n_cycles:
            self.done = True
        else:
            self._send_for(self.j)

    def finish(self) -> None:
        """Send the frames after the last cycle (the log's tail) and wait for the wheel to see them."""
        if self.complete:
            self.complete = self.wheel.wait_frames(self.player.send_all(), self.wait_s)
