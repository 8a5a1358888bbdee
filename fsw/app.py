"""The flight software's control cycle: composition of the pure step functions.

One call of ``FlightSoftware.step(inputs)`` is one rate-group cycle (REQ APP-001); it is made only
by ``fsw.loop.FlightLoop`` (tests/test_architecture.py). Four short stages::

    supervise (drive faults -> SAFE) -> read tachs (validate, decode) -> attitude (PID +
    allocation, or an external torque request) -> wheels (compensation: viscous/coulomb FF,
    offset, dither; limiter + failsafe) -> CycleOutputs (commands + status)

The first is this module's; the other three are ``fsw.cycle.vehicle_cycle``, the cycle on plain
numbers that the compiled populations run too. ``step`` makes the inputs plain for it (any value of
any field: a type it cannot take becomes the value that fails the same check) and builds the
messages and the events' texts from what it returns.

``step`` builds no record: a telemetry sink (``fsw.telemetry.recorder``) turns the cycle's
``CycleInputs`` and ``CycleOutputs`` into one row of the channel dictionary when there is one.

Timing contract (REQ APP-002): the samples passed at cycle time ``t_k`` were taken at or before
``t_k``; the commands returned are meant to act from ``t_k`` until ``t_(k+1)`` (zero-order hold).
A backend with computation delay applies them one cycle later (``controller.command_delay``).
The first cycle after reset differences nothing: rates come from the gyro and the tach, never
from differencing, and the integrator starts at zero.

Determinism (REQ APP-003): the outputs are a function of the inputs and of the state carried in
this object, which is itself a function of past inputs; nothing reads a clock or a random source.

Totality (REQ APP-004): ``step`` takes any inputs (NaN, infinities, huge or non-integer values,
missing samples, lists of the wrong length, unknown statuses) without raising, and every field of
every ``WheelCommand`` it returns is finite and within the torque limit. Each stage is total on its
own, nothing is wrapped in a catch-all: the validator rejects a sample it cannot use (a verdict), a
non-finite cycle time is replaced by the last good one and rejects every sample of the cycle, a
missing or non-finite torque request is taken as zero, an attitude outside the physical range
(``ATT_Q_MAX``, ``ATT_RATE_MAX_RAD_S``) is rejected before it reaches the controller, and a
torque the controller cannot compute finitely is zeroed; each of these emits ``INPUT_REJECTED``
(or ``TACH_REJECTED`` / ``ATT_REJECTED``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rwdither.fsw import cycle as cy
from rwdither.fsw import events as ev
from rwdither.fsw.config import CompensationParams, ControllerParams, VehicleParams, short_repr
from rwdither.fsw.control import adaptive as adp
from rwdither.fsw.control.attitude import AttitudeGains, AttitudeState
from rwdither.fsw.control.compensation import CompState
from rwdither.fsw.cycle import ATT_Q_MAX, ATT_RATE_MAX_RAD_S  # noqa: F401 (re-exported)
from rwdither.fsw.errors import ExitCode, RwditherError
from rwdither.fsw.health.validator import SEQ_MAX, ValidatorState, Verdict, as_int, plain_tach
from rwdither.fsw.health.validator import as_finite_float as _finite
from rwdither.fsw.interfaces import CycleInputs, CycleOutputs, Mode, SampleStatus, TachFormat, WheelCommand, WheelStatus
from rwdither.fsw.telemetry.channels import output_columns, record_columns  # noqa: F401 (re-exported)

_SAT_OK = SampleStatus.OK
# A message type's instance built without the generated ``__new__`` (a Python-level call costing
# ~0.3 us): ``_tn(Cls, (every field, in order))`` is the same NamedTuple, made in C. Only where every
# field is given, on the per-cycle path. Keyword construction of the same messages would cost about a
# quarter of a step (benchmarks/bench_named_tuples.py, measured side by side), so it stays positional.
_tn: Any = tuple.__new__


@dataclass(frozen=True)
class FlightTables:
    controller: ControllerParams
    compensation: CompensationParams
    tach: TachFormat
    vehicle: VehicleParams | None     # None: no attitude control (bench torque-profile runs)
    wheel_inertia_kg_m2: float

    @staticmethod
    def from_config(cfg, attitude: bool = True) -> FlightTables:
        return FlightTables(cfg.controller, cfg.compensation, cfg.tach_format(),
                            cfg.vehicle if attitude else None, cfg.wheel.inertia_kg_m2)


class StateError(RwditherError, ValueError):
    """A flight-software state (a log's meta ``initial_state``, a checkpoint) that does not restore;
    the message names the key."""

    exit_code = ExitCode.BAD_INPUT


_NO_RESTORE = "flight-software state does not restore"
_INT64_MAX = (1 << 63) - 1
_MISSING = object()


def _st_get(state: dict, key: str) -> Any:
    v = state.get(key, _MISSING)
    if v is _MISSING:
        raise StateError(f"{_NO_RESTORE}: missing key {key!r}")
    return v


def _st_list(state: dict, key: str, n: int, what: str = "wheel") -> list:
    """``state[key]``: a list of ``n`` entries (one per wheel, or per ``what``)."""
    v = _st_get(state, key)
    if not isinstance(v, (list, tuple)):
        raise StateError(f"{_NO_RESTORE}: {key!r}: not a list, got {short_repr(v, 60)}")
    if len(v) != n:
        raise StateError(f"{_NO_RESTORE}: {key!r}: the state has {len(v)} {what}(s), this flight code {n}")
    return list(v)


def _st_int(v: Any, key: str, lo: int, hi: int, *, none: bool = False) -> Any:
    if v is None and none:
        return None
    i = as_int(v)
    if i is None or not lo <= i <= hi:
        raise StateError(f"{_NO_RESTORE}: {key!r}: {short_repr(v, 60)} is not an integer in {lo}..{hi}"
                         + (" or null" if none else ""))
    return i


def _st_float(v: Any, key: str) -> float:
    f = None if isinstance(v, bool) else _finite(v)
    if f is None:
        raise StateError(f"{_NO_RESTORE}: {key!r}: {short_repr(v, 60)} is not a finite number")
    return f


def _st_bool(v: Any, key: str) -> bool:
    if isinstance(v, bool) or (type(v) is int and v in (0, 1)):
        return bool(v)
    raise StateError(f"{_NO_RESTORE}: {key!r}: {short_repr(v, 60)} is not true/false")


def _st_enum(v: Any, key: str, enum: Any) -> Any:
    i = as_int(v)
    try:
        if i is None:
            raise ValueError
        return enum(i)
    except ValueError:
        raise StateError(f"{_NO_RESTORE}: {key!r}: {short_repr(v, 60)} is not a {enum.__name__} "
                         f"({', '.join(f'{int(m)}={m.name}' for m in enum)})") from None


class FlightSoftware:
    """The flight application for ``n_wheels`` wheels. Deterministic given its inputs.

    ``tables`` holds the validated configuration it flies; the state it carries between cycles is
    exactly what ``snapshot()`` returns and ``restore()`` takes (a warm start handed from one backend
    to another is logged with it, so a replay starts where the flight code started).

    The cycle's arithmetic is ``fsw.cycle.vehicle_cycle`` on plain numbers (the one source the
    compiled populations run too); this class makes any input plain (type checks, the events of
    inputs it cannot take), keeps the state list ``S`` and turns the outputs and events into messages.
    """

    def __init__(self, tables: FlightTables, n_wheels: int = 3, mode: Mode = Mode.CONTROL) -> None:
        self.tables = tables
        self.n = n_wheels
        c = tables.controller
        self.period_s = 1.0 / c.rate_hz
        gains = None
        if tables.vehicle is not None:
            gains = self.gains = AttitudeGains.from_bandwidth(tables.vehicle.inertia_kg_m2, c.bandwidth_rad_s,
                                                              c.damping_ratio, c.integral_time_s)
        comp = tables.compensation
        a = comp.adaptive
        # the in-flight friction estimator (fsw.control.adaptive), one per compensated wheel
        self.adapt_prior = (adp.make_prior(a, comp, tables.wheel_inertia_kg_m2, tables.tach.lsb_rad_s,
                                           tables.tach.quantization == "truncate", self.period_s)
                            if a.enabled else None)
        self.P = cy.params(tables, n_wheels, gains)
        self.S = self.initial_state_list()
        self.S[cy.S_MODE] = int(mode)
        self.events = ev.EventLog()
        self._I = [0.0] * cy.input_len(n_wheels)
        self._O = [0.0] * cy.output_len(n_wheels)
        self._E = [0.0] * (cy.EV_LEN * cy.event_capacity(n_wheels))
        self._reasons: list = [None] * n_wheels      # a rejected request's reason, per wheel (events)

    def initial_state_list(self) -> list:
        """The state ``S`` of a flight code that has flown no cycle (``fsw.cycle`` layout)."""
        s: list = [int(Mode.CONTROL), 0, 0, 0, -1, 0.0, 0.0, 0.0, 0.0]
        prior = self.adapt_prior if self.adapt_prior is not None else adp.make_prior(
            self.tables.compensation.adaptive, self.tables.compensation, self.tables.wheel_inertia_kg_m2,
            self.tables.tach.lsb_rad_s, self.tables.tach.quantization == "truncate", self.period_s)
        for _ in range(self.n):
            s += list(CompState()) + [-1, 0] + list(adp.initial_state(prior))
        return s

    # --- the state, by name (views of S) -----------------------------------------------------------
    @property
    def mode(self) -> Mode:
        return Mode(self.S[cy.S_MODE])

    @mode.setter
    def mode(self, m: Mode) -> None:
        self.S[cy.S_MODE] = int(m)

    @property
    def cycle(self) -> int:
        return self.S[cy.S_CYCLE]

    @property
    def tach_rejects(self) -> int:
        return self.S[cy.S_TACH_REJECTS]

    @property
    def clamps(self) -> int:
        return self.S[cy.S_CLAMPS]

    @property
    def last_t_s(self) -> float:
        """The last finite cycle time (stands in for a non-finite one)."""
        return self.S[cy.S_LAST_T]

    @property
    def last_att_seq(self) -> int | None:
        q = self.S[cy.S_LAST_ATT_SEQ]
        return None if q < 0 else q

    @property
    def att_state(self) -> AttitudeState:
        return AttitudeState(tuple(self.S[cy.S_INT:cy.S_INT + 3]))

    def _wheel(self, i: int) -> int:
        return cy.S_WHEELS + i * cy.W_LEN

    @property
    def comp_state(self) -> list[CompState]:
        return [_tn(CompState, self.S[self._wheel(i) + cy.W_COMP:self._wheel(i) + cy.W_COMP + 7]) for i in range(self.n)]

    @property
    def val_state(self) -> list[ValidatorState]:
        return [ValidatorState(self._seq_or_none(self.S[self._wheel(i) + cy.W_VAL_SEQ])) for i in range(self.n)]

    @staticmethod
    def _seq_or_none(q: int) -> int | None:
        return None if q < 0 else q

    @property
    def last_verdict(self) -> list[Verdict]:
        return [Verdict(self.S[self._wheel(i) + cy.W_VERDICT]) for i in range(self.n)]

    @property
    def adapt_state(self) -> list[adp.AdaptState]:
        """Each wheel's estimator state (empty without ``compensation.adaptive``)."""
        if self.adapt_prior is None:
            return []
        return [_tn(adp.AdaptState, self.S[self._wheel(i) + cy.W_ADAPT:self._wheel(i) + cy.W_ADAPT + adp.N_AS])
                for i in range(self.n)]

    def forget_seq(self, i: int) -> None:
        """Wheel ``i``'s tach becomes a new source: the validator takes any first sequence number."""
        self.S[self._wheel(i) + cy.W_VAL_SEQ] = -1

    def set_mode(self, t_s: float, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self.events.emit(t_s, ev.MODE_CHANGE, old=self.mode.name, new=mode.name, why=why)
            self.mode = mode

    # --- state hand-over (warm starts, replay) ---------------------------------------------
    def snapshot(self) -> dict:
        """The state carried between cycles as plain JSON values (floats round-trip exactly); with
        ``compensation.adaptive`` on, ``adapt`` holds each wheel's estimator state."""
        S = self.S
        snap = {"mode": int(S[cy.S_MODE]), "cycle": S[cy.S_CYCLE], "tach_rejects": S[cy.S_TACH_REJECTS],
                "clamps": S[cy.S_CLAMPS], "last_att_seq": self.last_att_seq,
                "att_integral_rad_s": list(S[cy.S_INT:cy.S_INT + 3]),
                "comp": [S[self._wheel(i) + cy.W_COMP:self._wheel(i) + cy.W_COMP + 7] for i in range(self.n)],
                "val_last_seq": [self._seq_or_none(S[self._wheel(i) + cy.W_VAL_SEQ]) for i in range(self.n)],
                "last_verdict": [int(S[self._wheel(i) + cy.W_VERDICT]) for i in range(self.n)],
                "event_counts": {str(k): v for k, v in self.events.counts.items()},
                "events_total": self.events.total, "last_t_s": S[cy.S_LAST_T]}
        if self.adapt_prior is not None:
            snap["adapt"] = [S[self._wheel(i) + cy.W_ADAPT:self._wheel(i) + cy.W_ADAPT + adp.N_AS]
                             for i in range(self.n)]
        return snap

    def _restore_adapt(self, state: dict) -> list:
        """The estimator states of ``state["adapt"]`` (checked), or fresh ones when the state has
        none (a snapshot of a flight code without the estimator)."""
        if self.adapt_prior is None:
            return []
        if "adapt" not in state:
            return [adp.initial_state(self.adapt_prior) for _ in range(self.n)]
        out = []
        fields = adp.AdaptState._fields
        ints = {"status": 3, "converged": 1, "updates": _INT64_MAX, "bound_hits": _INT64_MAX, "chain": 1,
                "cmd_ok": 1, "cmd2_ok": 1}
        for i, a in enumerate(_st_list(state, "adapt", self.n)):
            if not isinstance(a, (list, tuple)) or len(a) != len(fields):
                raise StateError(f"{_NO_RESTORE}: 'adapt[{i}]': not a list of {len(fields)} values "
                                 f"({', '.join(fields)}), got {short_repr(a, 60)}")
            vals = [_st_int(v, f"adapt[{i}].{k}", 0, ints[k]) if k in ints else _st_float(v, f"adapt[{i}].{k}")
                    for k, v in zip(fields, a, strict=True)]
            out.append(adp.AdaptState(*vals))
        return out

    def restore(self, state: dict) -> None:
        """Take over a ``snapshot()`` (of a flight code with the same number of wheels).

        Every field is checked before any is taken over: its type (integers are ints, never bools
        or floats; floats are numbers), finiteness, range (counters and the cycle 0..2**63-1, a
        sequence number 0..SEQ_MAX or null, a mode / verdict one of its enum, a sign -1/0/1) and
        one entry per wheel. A state that is not one raises ``StateError`` naming the key, and
        this flight code is left as it was. ``last_t_s`` may be absent (older snapshots): 0.0.
        """
        if not isinstance(state, dict):
            raise StateError(f"{_NO_RESTORE}: not an object ({type(state).__name__})")
        n = self.n
        comp_raw = _st_list(state, "comp", n)
        comp = []
        for i, c in enumerate(comp_raw):
            if not isinstance(c, (list, tuple)) or len(c) != len(CompState._fields):
                raise StateError(f"{_NO_RESTORE}: 'comp[{i}]': not a list of {len(CompState._fields)} values "
                                 f"({', '.join(CompState._fields)}), got {short_repr(c, 60)}")
            key = f"comp[{i}]"
            comp.append(CompState(
                _st_int(c[0], f"{key}.last_tach_sign", -1, 1), _st_int(c[1], f"{key}.last_sign", -1, 1),
                _st_bool(c[2], f"{key}.in_window"),
                *(_st_float(v, f"{key}.{k}") for k, v in zip(CompState._fields[3:], c[3:], strict=True))))
        val = [_st_int(v, f"val_last_seq[{i}]", 0, SEQ_MAX, none=True)
               for i, v in enumerate(_st_list(state, "val_last_seq", n))]
        verdicts = [_st_enum(v, f"last_verdict[{i}]", Verdict)
                    for i, v in enumerate(_st_list(state, "last_verdict", n))]
        mode = _st_enum(_st_get(state, "mode"), "mode", Mode)
        cycle = _st_int(_st_get(state, "cycle"), "cycle", 0, _INT64_MAX)
        tach_rejects = _st_int(_st_get(state, "tach_rejects"), "tach_rejects", 0, _INT64_MAX)
        clamps = _st_int(_st_get(state, "clamps"), "clamps", 0, _INT64_MAX)
        last_att_seq = _st_int(_st_get(state, "last_att_seq"), "last_att_seq", 0, SEQ_MAX, none=True)
        integral = _st_list(state, "att_integral_rad_s", 3, "component")
        att = [_st_float(v, f"att_integral_rad_s[{i}]") for i, v in enumerate(integral)]
        counts_raw = _st_get(state, "event_counts")
        if not isinstance(counts_raw, dict):
            raise StateError(f"{_NO_RESTORE}: 'event_counts': not an object of event id -> count, "
                             f"got {short_repr(counts_raw, 60)}")
        counts = {}
        for k, v in counts_raw.items():
            eid = k if type(k) is int else (int(k) if isinstance(k, str) and k.isascii() and k.isdigit()
                                               and len(k) <= 18 else None)
            if eid is None or eid < 0:
                raise StateError(f"{_NO_RESTORE}: 'event_counts': key {short_repr(k, 40)} is not an event id "
                                 f"(a non-negative integer)")
            counts[eid] = _st_int(v, f"event_counts[{k}]", 0, _INT64_MAX)
        total = _st_int(_st_get(state, "events_total"), "events_total", 0, _INT64_MAX)
        last_t_s = _st_float(state["last_t_s"], "last_t_s") if "last_t_s" in state else 0.0
        adapt = self._restore_adapt(state)
        # every field checked: take them over
        s = [int(mode), cycle, tach_rejects, clamps, -1 if last_att_seq is None else last_att_seq, last_t_s, *att]
        kept = self.initial_state_list()
        for i in range(n):
            w = self._wheel(i)
            a = list(adapt[i]) if adapt else kept[w + cy.W_ADAPT:w + cy.W_LEN]
            s += list(comp[i]) + [-1 if val[i] is None else val[i], int(verdicts[i])] + a
        self.S = s
        self.events.counts, self.events.total = counts, total

    # --- the cycle ---------------------------------------------------------------------------
    def step(self, inputs: CycleInputs) -> CycleOutputs:
        """One cycle (REQ APP-001). Called only by ``fsw.loop.FlightLoop``."""
        t_s = inputs.t_s
        time_ok = type(t_s) is float and t_s - t_s == 0.0
        if not time_ok:
            t = _finite(t_s)
            time_ok = t is not None
            if t is None:
                t = self.S[cy.S_LAST_T]
                self.events.emit(t, ev.INPUT_REJECTED, what="cycle time", reason=f"{t_s!r}",
                                 action="every sample of the cycle rejected")
            t_s = t
        if inputs.drive_faults:
            self._supervise(t_s, inputs.drive_faults)
        IN = self._I
        IN[cy.I_T] = t_s
        IN[cy.I_TIME_OK] = time_ok
        self._plain_tachs(IN, inputs.tachs, t_s)
        self._plain_attitude(IN, inputs.att, t_s, time_ok)
        request_nm = inputs.request_nm
        if request_nm is not None:
            self._plain_requests(IN, request_nm)
        else:
            IN[cy.I_REQ] = False
        ne = cy.vehicle_cycle(self.S, self.P, IN, self._O, self._E)
        if ne:
            self._events(t_s, ne)
        OUT = self._O
        n = self.n
        if n == 3:
            cmds = (_tn(WheelCommand, OUT[7:15]), _tn(WheelCommand, OUT[36:44]), _tn(WheelCommand, OUT[65:73]))
            wheels = (_tn(WheelStatus, OUT[15:36]), _tn(WheelStatus, OUT[44:65]), _tn(WheelStatus, OUT[73:94]))
        else:
            a = cy.O_WHEELS
            cmds = tuple(_tn(WheelCommand, OUT[a + i * cy.OW_LEN:a + i * cy.OW_LEN + cy.N_CMD]) for i in range(n))
            wheels = tuple(_tn(WheelStatus, OUT[a + i * cy.OW_LEN + cy.OW_STATUS:a + (i + 1) * cy.OW_LEN])
                           for i in range(n))
        return _tn(CycleOutputs, (OUT[cy.O_CYCLE], cmds, wheels, OUT[cy.O_MODE], (OUT[2], OUT[3], OUT[4]),
                                  OUT[cy.O_TACH_REJECTS], OUT[cy.O_CLAMPS], self.events.total))

    def _plain_tachs(self, IN: list, tachs, t_s: float) -> None:
        """Each wheel's tach sample into ``IN`` as ``validator.plain_tach`` makes it."""
        n = self.n
        if tachs is None:
            tachs = ()
        ntach = len(tachs)
        timeout_s = self.tables.controller.tach_timeout_s
        b = cy.I_WHEELS
        S = self.S
        for i in range(n):
            s = tachs[i] if i < ntach else None
            if s is None:
                IN[b] = False
            else:
                t, c, sg, q, st = s
                if type(t) is float and type(c) is int and type(sg) is int and type(q) is int:
                    IN[b:b + 6] = (True, 0 if st is _SAT_OK else (0 if st == _SAT_OK else 1), t, c, sg, q)
                else:
                    last = S[cy.S_WHEELS + i * cy.W_LEN + cy.W_VAL_SEQ]
                    IN[b] = True
                    IN[b + 1:b + 6] = plain_tach(s, None if last < 0 else last, t_s, timeout_s)
            b += cy.IW_LEN

    def _plain_attitude(self, IN: list, att, t_s: float, time_ok: bool) -> None:
        """The attitude sample into ``IN``: its status, stamp and seq as plain numbers, and whether its
        quaternion (4) and rate (3) are that many numbers (then as floats)."""
        if att is None:
            IN[cy.I_ATT] = False
            return
        IN[cy.I_ATT] = True
        IN[cy.I_ATT_OK] = att.status == _SAT_OK
        at = att.t_s
        if type(at) is not float:
            try:
                fresh = time_ok and t_s - at <= self.tables.controller.tach_timeout_s
            except (TypeError, OverflowError):
                fresh = False
            at = t_s if fresh else math.nan
        IN[cy.I_ATT_T] = at
        seq = att.seq
        if type(seq) is not int:
            q = as_int(seq)
            seq = -1 if q is None else q
        IN[cy.I_ATT_SEQ] = seq
        q, w = att.q_bl, att.rate_rad_s
        try:
            if len(q) != 4 or len(w) != 3:
                raise TypeError
            IN[cy.I_Q:cy.I_Q + 7] = (float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(w[0]), float(w[1]),
                                    float(w[2]))
            IN[cy.I_ATT_SHAPE] = True
        except (TypeError, ValueError, OverflowError):
            IN[cy.I_ATT_SHAPE] = False

    def _plain_requests(self, IN: list, request_nm) -> None:
        """An external request per wheel; a missing or non-finite one is taken as zero (and reported)."""
        IN[cy.I_REQ] = True
        try:
            nr = len(request_nm)
        except TypeError:
            request_nm, nr = (), 0
        b = cy.I_WHEELS
        for i in range(self.n):
            r = _finite(request_nm[i]) if i < nr else None
            if r is None:
                self._reasons[i] = "missing" if i >= nr else f"{request_nm[i]!r}"
            IN[b + cy.IW_REQ] = 0.0 if r is None else r
            IN[b + cy.IW_REQ_OK] = r is not None
            b += cy.IW_LEN

    def _events(self, t_s: float, ne: int) -> None:
        """The events ``vehicle_cycle`` wrote, as messages, in order."""
        emit_core_events(self.events, t_s, self._E, ne, self.tables.controller.torque_limit_nm, self._reasons)

    def _supervise(self, t_s: float, drive_faults) -> None:
        """A backend's drive-fault verdicts -> SAFE (latched)."""
        for i, f in enumerate(drive_faults):
            if f and self.mode != Mode.SAFE:
                self.events.emit(t_s, ev.DRIVE_FAULT, wheel=i, fault=f)
                self.set_mode(t_s, Mode.SAFE, f"wheel {i}: {f}")


_FROZEN_WHY = {adp.W_FROZEN_RATE: "tach below min_rate_rad_s",
               adp.W_FROZEN_INTERVAL: "an interval not learnable: clamped, dithered, disabled, a gap or a sign change"}


def emit_core_events(log: ev.EventLog, t_s: float, E, ne: int, limit_nm: float, reasons=None) -> None:
    """Emit the ``ne`` events of ``fsw.cycle``'s buffer ``E`` (``EV_LEN`` numbers each) into ``log``:
    the same events, with the same texts, the flight code has always emitted. ``reasons[i]``: why
    wheel ``i``'s external request was rejected. A compiled population's events go through here too."""
    emit = log.emit
    L = cy.EV_LEN
    for k in range(ne):
        code, wheel = int(E[k * L]), int(E[k * L + 1])
        a, b, c, d, e = E[k * L + 2:k * L + 7]
        if code == cy.EV_TACH_REJECTED:
            emit(t_s, ev.TACH_REJECTED, wheel=wheel, reason=Verdict(int(a)).name)
        elif code == cy.EV_TACH_RECOVERED:
            emit(t_s, ev.TACH_RECOVERED, wheel=wheel)
        elif code == cy.EV_ATT_REJECTED:
            emit(t_s, ev.ATT_REJECTED, reason="status/age/seq/finite")
        elif code == cy.EV_REQUEST_REJECTED:
            emit(t_s, ev.INPUT_REJECTED, what=f"wheel {wheel}: torque request",
                 reason=reasons[wheel] if reasons is not None else "?", action="taken as zero")
        elif code == cy.EV_ATT_TORQUE:
            emit(t_s, ev.INPUT_REJECTED, what="attitude torque", reason="not finite", action="torque requests zeroed")
        elif code == cy.EV_ADAPT:
            what = int(a)
            if what in (adp.W_START, adp.W_RESUME):
                emit(t_s, ev.ADAPT_START, wheel=wheel, how="starts" if what == adp.W_START else "resumes", b2=b, d=c)
            elif what == adp.W_CONVERGED:
                emit(t_s, ev.ADAPT_CONVERGED, wheel=wheel, b2=b, sb2=d, d=c, sd=e)
            elif what in _FROZEN_WHY:
                emit(t_s, ev.ADAPT_FROZEN, wheel=wheel, why=_FROZEN_WHY[what], b2=b, d=c)
            elif what == adp.W_BOUND:
                emit(t_s, ev.ADAPT_BOUND, wheel=wheel, b2=b, d=c)
            elif what == adp.W_RESET:
                emit(t_s, ev.ADAPT_FAULT, wheel=wheel, what="estimates reset to the configured values on a fault "
                                                          "(tach rejected or drive disabled)")
            elif what == adp.W_FAULT:
                emit(t_s, ev.ADAPT_FAULT, wheel=wheel,
                     what="estimates held on a fault (tach rejected or drive disabled)")
            else:  # rejected
                emit(t_s, ev.ADAPT_FAULT, wheel=wheel, what="update rejected (covariance not positive definite)")
        elif code == cy.EV_WINDOW_ENTER:
            emit(t_s, ev.WINDOW_ENTER, wheel=wheel, sign=int(a))
        elif code == cy.EV_WINDOW_EXIT:
            emit(t_s, ev.WINDOW_EXIT, wheel=wheel)
        else:  # EV_CLAMPED
            emit(t_s, ev.CMD_CLAMPED, wheel=wheel, limit=limit_nm)
