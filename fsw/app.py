"""The flight software's control cycle: composition of the pure step functions.

One call of ``FlightSoftware.step(inputs)`` is one rate-group cycle (REQ APP-001); it is made only
by ``fsw.loop.FlightLoop`` (tests/test_architecture.py). Four short stages::

    supervise (drive faults -> SAFE) -> read tachs (validate, decode) -> attitude (PID +
    allocation, or an external torque request) -> wheels (compensation: viscous/coulomb FF,
    offset, dither; limiter + failsafe) -> CycleOutputs (commands + status)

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

from rwdither.fsw import events as ev
from rwdither.fsw.config import CompensationParams, ControllerParams, VehicleParams, short_repr
from rwdither.fsw.control import adaptive as adp
from rwdither.fsw.control.attitude import AttitudeGains, AttitudeState, allocate, attitude_step
from rwdither.fsw.control.compensation import CompState, compensation_step
from rwdither.fsw.control.limiter import limit_torque
from rwdither.fsw.errors import ExitCode, RwditherError
from rwdither.fsw.health.validator import SEQ_MAX, ValidatorState, Verdict, as_int, seq_advanced, validate_tach
from rwdither.fsw.health.validator import as_finite_float as _finite
from rwdither.fsw.interfaces import CycleInputs, CycleOutputs, Mode, SampleStatus, TachFormat, WheelCommand, WheelStatus
from rwdither.fsw.telemetry.channels import output_columns, record_columns  # noqa: F401 (re-exported)

_V_OK = Verdict.OK
_DISABLED = (0, 0.0, 0.0, 0.0)     # dither_enabled, amplitude, frequency, t0 of a command without dither
_TIMEOUT = Verdict.TIMEOUT
ATT_Q_MAX = 1.0 + 1e-6             # |quaternion component| of a usable attitude sample
ATT_RATE_MAX_RAD_S = 100.0         # |body rate| of a usable attitude sample (far beyond any slew)
_SAT_OK = SampleStatus.OK
# A message type's instance built without the generated ``__new__`` (a Python-level call costing
# ~0.3 us): ``_tn(Cls, (every field, in order))`` is the same NamedTuple, made in C. Only where every
# field is given, on the per-cycle path. Keyword construction of the same messages would cost about a
# quarter of a step (benchmarks/bench_named_tuples.py, measured side by side), so it stays positional.
_tn: Any = tuple.__new__


def _usable_attitude(att) -> bool:
    """Quaternion of 4 and rate of 3 components, each finite and in the physical range."""
    q, w = att.q_bl, att.rate_rad_s
    try:
        if len(q) != 4 or len(w) != 3:
            return False
        qm, wm = ATT_Q_MAX, ATT_RATE_MAX_RAD_S
        return (abs(q[0]) <= qm and abs(q[1]) <= qm and abs(q[2]) <= qm and abs(q[3]) <= qm
                and abs(w[0]) <= wm and abs(w[1]) <= wm and abs(w[2]) <= wm)
    except TypeError:
        return False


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
    """

    def __init__(self, tables: FlightTables, n_wheels: int = 3, mode: Mode = Mode.CONTROL) -> None:
        self.tables = tables
        self.n = n_wheels
        self.mode = mode
        c = tables.controller
        self.period_s = 1.0 / c.rate_hz
        if tables.vehicle is not None:
            self.gains = AttitudeGains.from_bandwidth(tables.vehicle.inertia_kg_m2, c.bandwidth_rad_s,
                                                      c.damping_ratio, c.integral_time_s)
        self.att_state = AttitudeState()
        self.comp_state = [CompState() for _ in range(n_wheels)]
        self.val_state = [ValidatorState() for _ in range(n_wheels)]
        self.last_verdict = [Verdict.OK] * n_wheels
        self.last_att_seq: int | None = None
        self.last_t_s = 0.0                 # the last finite cycle time (stands in for a non-finite one)
        self.cycle = 0
        self.tach_rejects = 0
        self.clamps = 0
        self.events = ev.EventLog()
        self._tach_bias = 0.5 * tables.tach.lsb_rad_s if tables.tach.quantization == "truncate" else 0.0
        comp = tables.compensation
        a = comp.adaptive
        # the in-flight friction estimator (fsw.control.adaptive), one per compensated wheel
        self.adapt_prior = (adp.make_prior(a, comp, tables.wheel_inertia_kg_m2, tables.tach.lsb_rad_s,
                                           tables.tach.quantization == "truncate", self.period_s)
                            if a.enabled else None)
        self.adapt_state = [adp.initial_state(self.adapt_prior) for _ in range(n_wheels)] \
            if self.adapt_prior is not None else []
        self._adapt_delay = c.command_delay == "one_cycle"
        self._fixed_ff = (comp.coulomb_nm, comp.viscous_nm_s_rad, 0.0, 0.0, 0)

    def set_mode(self, t_s: float, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self.events.emit(t_s, ev.MODE_CHANGE, old=self.mode.name, new=mode.name, why=why)
            self.mode = mode

    # --- state hand-over (warm starts, replay) ---------------------------------------------
    def snapshot(self) -> dict:
        """The state carried between cycles as plain JSON values (floats round-trip exactly); with
        ``compensation.adaptive`` on, ``adapt`` holds each wheel's estimator state."""
        snap = {"mode": int(self.mode), "cycle": self.cycle, "tach_rejects": self.tach_rejects,
                "clamps": self.clamps, "last_att_seq": self.last_att_seq,
                "att_integral_rad_s": list(self.att_state.integral_rad_s),
                "comp": [list(st) for st in self.comp_state],
                "val_last_seq": [st.last_seq for st in self.val_state],
                "last_verdict": [int(v) for v in self.last_verdict],
                "event_counts": {str(k): v for k, v in self.events.counts.items()},
                "events_total": self.events.total, "last_t_s": self.last_t_s}
        if self.adapt_prior is not None:
            snap["adapt"] = [list(st) for st in self.adapt_state]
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
        val = [ValidatorState(_st_int(v, f"val_last_seq[{i}]", 0, SEQ_MAX, none=True))
               for i, v in enumerate(_st_list(state, "val_last_seq", n))]
        verdicts = [_st_enum(v, f"last_verdict[{i}]", Verdict)
                    for i, v in enumerate(_st_list(state, "last_verdict", n))]
        mode = _st_enum(_st_get(state, "mode"), "mode", Mode)
        cycle = _st_int(_st_get(state, "cycle"), "cycle", 0, _INT64_MAX)
        tach_rejects = _st_int(_st_get(state, "tach_rejects"), "tach_rejects", 0, _INT64_MAX)
        clamps = _st_int(_st_get(state, "clamps"), "clamps", 0, _INT64_MAX)
        last_att_seq = _st_int(_st_get(state, "last_att_seq"), "last_att_seq", 0, SEQ_MAX, none=True)
        integral = _st_list(state, "att_integral_rad_s", 3, "component")
        att = AttitudeState(tuple(_st_float(v, f"att_integral_rad_s[{i}]") for i, v in enumerate(integral)))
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
        self.adapt_state = adapt
        self.mode, self.cycle, self.tach_rejects, self.clamps = mode, cycle, tach_rejects, clamps
        self.last_att_seq, self.att_state, self.comp_state, self.val_state = last_att_seq, att, comp, val
        self.last_verdict = verdicts
        self.events.counts, self.events.total = counts, total
        self.last_t_s = last_t_s

    # --- the cycle ---------------------------------------------------------------------------
    def step(self, inputs: CycleInputs) -> CycleOutputs:
        """One cycle (REQ APP-001). Called only by ``fsw.loop.FlightLoop``."""
        t_s = inputs.t_s
        time_ok = type(t_s) is float and t_s - t_s == 0.0
        if not time_ok:
            t = _finite(t_s)
            time_ok = t is not None
            if t is None:
                t = self.last_t_s
                self.events.emit(t, ev.INPUT_REJECTED, what="cycle time", reason=f"{t_s!r}",
                                 action="every sample of the cycle rejected")
            t_s = t
        self.last_t_s = t_s
        if inputs.drive_faults:
            self._supervise(t_s, inputs.drive_faults)
        rates, valid, signs, verdicts = self._read_tachs(t_s, inputs.tachs, time_ok)
        requests, err = self._attitude(t_s, inputs, rates, time_ok)
        cmds, wheels = self._wheels(t_s, requests, rates, valid, signs, verdicts)
        out = _tn(CycleOutputs, (self.cycle, cmds, wheels, int(self.mode), err, self.tach_rejects, self.clamps,
                                 self.events.total))
        self.cycle += 1
        return out

    def _supervise(self, t_s: float, drive_faults) -> None:
        """A backend's drive-fault verdicts -> SAFE (latched)."""
        for i, f in enumerate(drive_faults):
            if f and self.mode != Mode.SAFE:
                self.events.emit(t_s, ev.DRIVE_FAULT, wheel=i, fault=f)
                self.set_mode(t_s, Mode.SAFE, f"wheel {i}: {f}")

    def _read_tachs(self, t_s: float, tachs, time_ok: bool = True) -> tuple[list, list, list, list]:
        """Validate and decode each wheel's tach sample; -> rates, validity, sign bits, verdicts.
        Without a usable cycle time (``time_ok`` False) no sample can be shown fresh: TIMEOUT."""
        n = self.n
        rates = [0.0] * n
        valid = [False] * n
        signs = [0] * n
        verdicts = [0] * n
        fmt, timeout_s, emit = self.tables.tach, self.tables.controller.tach_timeout_s, self.events.emit
        if tachs is None:
            tachs = ()
        ntach = len(tachs)
        for i in range(n):
            s = tachs[i] if i < ntach else None
            if time_ok:
                self.val_state[i], verdict, rate = validate_tach(self.val_state[i], s, t_s, timeout_s, fmt)
            else:
                verdict, rate = (_TIMEOUT if s is not None else Verdict.MISSING), 0.0
            ok = verdict is _V_OK
            valid[i] = ok
            rates[i] = rate
            if not ok:
                self.tach_rejects += 1
                emit(t_s, ev.TACH_REJECTED, wheel=i, reason=verdict.name)
                verdicts[i] = int(verdict)
            else:
                assert s is not None        # an OK verdict has a sample
                signs[i] = s.sign
                if self.last_verdict[i] is not _V_OK:
                    emit(t_s, ev.TACH_RECOVERED, wheel=i)
            self.last_verdict[i] = verdict
        return rates, valid, signs, verdicts

    def _attitude(self, t_s: float, inputs: CycleInputs, rates: list, time_ok: bool = True) -> tuple[list, tuple]:
        """The wheels' torque requests: the attitude controller's, or an external request."""
        n = self.n
        tb = self.tables
        att = inputs.att
        att_ok = False
        err = (0.0, 0.0, 0.0)
        if att is not None:
            seq = seq_advanced(att.seq, self.last_att_seq)
            try:
                fresh = time_ok and t_s - att.t_s <= tb.controller.tach_timeout_s    # False for NaN
            except (TypeError, OverflowError):
                fresh = False
            att_ok = att.status == _SAT_OK and fresh and seq is not None and _usable_attitude(att)
            if not att_ok:
                self.events.emit(t_s, ev.ATT_REJECTED, reason="status/age/seq/finite")
            if seq is not None:
                self.last_att_seq = seq
        request_nm = inputs.request_nm
        if request_nm is not None:
            requests = self._requests(t_s, request_nm)
        elif att_ok and tb.vehicle is not None:
            c = tb.controller
            jw = tb.wheel_inertia_kg_m2
            h = (jw * rates[0], jw * rates[1], jw * rates[2]) if n == 3 else \
                tuple([jw * rates[i] for i in range(n)] + [0.0] * (3 - n))
            self.att_state, tau, err = attitude_step(
                self.att_state, att.q_bl, att.rate_rad_s, h, self.period_s, self.gains,
                tb.vehicle.inertia_kg_m2, tb.vehicle.orbit_rate_rad_s, c.gyroscopic_ff, c.torque_limit_nm)
            requests = list(allocate(tau)) if n == 3 else list(allocate(tau))[:n]
            if not math.isfinite(sum(requests) + err[0] + err[1] + err[2]):
                # cannot happen for inputs in range; a controller that overflows commands nothing
                self.events.emit(t_s, ev.INPUT_REJECTED, what="attitude torque", reason="not finite",
                                 action="torque requests zeroed")
                requests = [r if math.isfinite(r) else 0.0 for r in requests]
                err = (err[0] if math.isfinite(err[0]) else 0.0, err[1] if math.isfinite(err[1]) else 0.0,
                       err[2] if math.isfinite(err[2]) else 0.0)
        else:
            requests = [0.0] * n
        return requests, err

    def _requests(self, t_s: float, request_nm) -> list:
        """An external request per wheel; a missing or non-finite one is taken as zero (and reported)."""
        n = self.n
        try:
            nr = len(request_nm)
        except TypeError:
            request_nm, nr = (), 0
        out = [0.0] * n
        for i in range(n):
            r = _finite(request_nm[i]) if i < nr else None
            if r is None:
                self.events.emit(t_s, ev.INPUT_REJECTED, what=f"wheel {i}: torque request",
                                 reason="missing" if i >= nr else f"{request_nm[i]!r}", action="taken as zero")
                r = 0.0
            out[i] = r
        return out

    def _adapt_event(self, t_s: float, i: int, what: str, st: adp.AdaptState) -> None:
        """The event of an estimator step's outcome (``adaptive.adapt_step``)."""
        b2, d = st.coulomb_nm, st.viscous_nm_s_rad
        emit = self.events.emit
        if what in ("start", "resume"):
            emit(t_s, ev.ADAPT_START, wheel=i, how="starts" if what == "start" else "resumes", b2=b2, d=d)
        elif what == "converged":
            s1, s2 = adp.sd(st)
            emit(t_s, ev.ADAPT_CONVERGED, wheel=i, b2=b2, sb2=s1, d=d, sd=s2)
        elif what == "frozen:rate":
            emit(t_s, ev.ADAPT_FROZEN, wheel=i, why="tach below min_rate_rad_s", b2=b2, d=d)
        elif what == "frozen:interval":
            emit(t_s, ev.ADAPT_FROZEN, wheel=i, why="an interval not learnable: clamped, dithered, disabled, "
                                                    "a gap or a sign change", b2=b2, d=d)
        elif what == "bound":
            emit(t_s, ev.ADAPT_BOUND, wheel=i, b2=b2, d=d)
        elif what == "reset":
            emit(t_s, ev.ADAPT_FAULT, wheel=i, what="estimates reset to the configured values on a fault "
                                                   "(tach rejected or drive disabled)")
        elif what == "fault":
            emit(t_s, ev.ADAPT_FAULT, wheel=i, what="estimates held on a fault (tach rejected or drive disabled)")
        else:  # rejected
            emit(t_s, ev.ADAPT_FAULT, wheel=i, what="update rejected (covariance not positive definite)")

    def _wheels(self, t_s: float, requests: list, rates: list, valid: list, signs: list,
                verdicts: list) -> tuple[tuple, tuple]:
        """Compensation, limiter and failsafe per wheel; -> commands and per-wheel status."""
        tb = self.tables
        emit = self.events.emit
        cmds: list[WheelCommand] = []
        status: list[WheelStatus] = []
        gate_mode = self.mode == Mode.CONTROL
        comp, wheels_on, bias, limit = tb.compensation, tb.compensation.wheels, self._tach_bias, \
            tb.controller.torque_limit_nm
        cycle = self.cycle
        prior = self.adapt_prior
        for i in range(self.n):
            st = self.comp_state[i]
            was_in = st.in_window
            on = wheels_on[i] if i < 3 else True
            learned = None
            adapt = self._fixed_ff
            if prior is not None and on:
                ast, what = adp.adapt_step(self.adapt_state[i], comp.adaptive, prior, rates[i], valid[i], gate_mode,
                                           t_s, self._adapt_delay)
                if what:
                    self._adapt_event(t_s, i, what, ast)
                b2, d = ast.coulomb_nm, ast.viscous_nm_s_rad
                learned = (b2, d, comp.offset_nm * (b2 / comp.coulomb_nm))
                s1, s2 = adp.sd(ast)
                adapt = (b2, d, s1, s2, ast.status)
            st, co = compensation_step(st, comp, on, rates[i], signs[i], requests[i], t_s, bias, learned)
            self.comp_state[i] = st
            (visc, coul, off, dfsw, in_win, sgn, d_req, d_amp, d_freq, d_t0, est) = co
            if in_win != was_in:
                if in_win:
                    emit(t_s, ev.WINDOW_ENTER, wheel=i, sign=sgn)
                else:
                    emit(t_s, ev.WINDOW_EXIT, wheel=i)
            gate = valid[i] and gate_mode
            req = requests[i]
            tq, amp, clamped = limit_torque(req + (visc + coul + off + dfsw), d_amp, limit, gate)
            if clamped:
                self.clamps += 1
                emit(t_s, ev.CMD_CLAMPED, wheel=i, limit=limit)
            if gate and d_req and amp > 0.0:
                cmds.append(_tn(WheelCommand, (t_s, tq, cycle, gate, True, amp, d_freq, d_t0)))
                d_on = 1
            else:
                cmds.append(_tn(WheelCommand, (t_s, tq, cycle, gate, False, 0.0, 0.0, 0.0)))
                d_on, amp, d_freq, d_t0 = _DISABLED
            if learned is not None:
                # what the drive holds until the next cycle: the torque the estimator learns from next
                self.adapt_state[i] = adp.record_command(ast, tq, gate and not clamped and not d_on)
            status.append(_tn(WheelStatus, (verdicts[i], rates[i], est, req, visc, coul, off, dfsw, 1 if in_win else 0,
                                             sgn, d_on, amp, d_freq, d_t0, tq, 1 if gate else 0) + adapt))
        return tuple(cmds), tuple(status)
