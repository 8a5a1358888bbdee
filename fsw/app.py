"""The flight software's control cycle: composition of the pure step functions.

One call of ``FlightSoftware.step`` is one rate-group cycle (REQ APP-001)::

    validate inputs -> decode tach -> attitude control (or an external torque request)
    -> allocation -> compensation (viscous/coulomb FF, offset, dither) -> limiter + failsafe
    -> commands + one telemetry record

Timing contract (REQ APP-002): the samples passed at cycle time ``t_k`` were taken at or before
``t_k``; the commands returned are meant to act from ``t_k`` until ``t_(k+1)`` (zero-order hold).
A backend with computation delay applies them one cycle later (``controller.command_delay``).
The first cycle after reset differences nothing: rates come from the gyro and the tach, never
from differencing, and the integrator starts at zero.

Absent inputs are logged as status TIMEOUT with time -1 and value 0 (never NaN).

Determinism (REQ APP-003): the outputs are a function of the inputs and of the state carried in
this object, which is itself a function of past inputs; nothing reads a clock or a random source.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rwdither.fsw import events as ev
from rwdither.fsw.config import CompensationParams, ControllerParams, VehicleParams
from rwdither.fsw.control.attitude import AttitudeGains, AttitudeState, allocate, attitude_step
from rwdither.fsw.control.compensation import CompState, compensation_step
from rwdither.fsw.control.limiter import limit_torque
from rwdither.fsw.health.validator import ValidatorState, Verdict, validate_tach
from rwdither.fsw.interfaces import AttitudeSample, Mode, SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

AXES = "xyz"
_TIMEOUT = int(SampleStatus.TIMEOUT)
_V_OK = Verdict.OK
_S_OK = SampleStatus.OK
_NO_ATTITUDE = {"att_t_s": -1.0, "att_seq": -1, "att_status": _TIMEOUT, "q_x": 0.0, "q_y": 0.0, "q_z": 0.0,
                "q_w": 1.0, "rate_x_rad_s": 0.0, "rate_y_rad_s": 0.0, "rate_z_rad_s": 0.0}
_NO_TACH = (-1.0, -1, 0, -1, _TIMEOUT)    # t_s, counts, sign, seq, status of an absent sample
_NO_TORQUE = {"torque_sensor_t_s": -1.0, "torque_sensor_seq": -1, "torque_sensor_nm": 0.0,
              "torque_sensor_status": _TIMEOUT}


_WHEEL_FIELDS = ("tach_t_s", "tach_counts", "tach_sign", "tach_seq", "tach_status", "drive_fault", "tach_verdict",
                 "rate_meas_rad_s", "rate_est_rad_s",
                 "request_nm", "viscous_nm", "coulomb_nm", "offset_nm", "dither_fsw_nm", "in_window", "comp_sign",
                 "dither_enabled", "dither_amp_nm", "dither_freq_rad_s", "dither_t0_s", "cmd_torque_nm", "enable")

_IN_FIELDS = ("tach_t_s", "tach_counts", "tach_sign", "tach_seq", "tach_status", "tach_verdict", "drive_fault",
              "rate_meas_rad_s")
_OUT_FIELDS = ("request_nm", "rate_est_rad_s", "viscous_nm", "coulomb_nm", "offset_nm", "dither_fsw_nm", "in_window",
               "comp_sign", "dither_enabled", "dither_amp_nm", "dither_freq_rad_s", "dither_t0_s", "cmd_torque_nm",
               "enable")
assert sorted(_IN_FIELDS + _OUT_FIELDS) == sorted(_WHEEL_FIELDS)


def record_columns(n_wheels: int) -> list[str]:
    """The telemetry record's columns (one record per cycle); also the replay format."""
    cols = ["cycle", "t_s", "mode", "slips", "lag_s",
            "att_t_s", "att_seq", "att_status", "q_x", "q_y", "q_z", "q_w",
            "rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s",
            "att_err_x_rad", "att_err_y_rad", "att_err_z_rad",
            "torque_sensor_t_s", "torque_sensor_seq", "torque_sensor_nm", "torque_sensor_status",
            "tach_rejects", "clamps", "events"]
    for i in range(n_wheels):
        cols += [f"{c}_{i}" for c in _WHEEL_FIELDS]
    return cols


# The columns a replay compares: everything the flight code computes.
def output_columns(n_wheels: int) -> list[str]:
    cols = ["mode", "att_err_x_rad", "att_err_y_rad", "att_err_z_rad", "tach_rejects", "clamps"]
    for i in range(n_wheels):
        cols += [f"{c}_{i}" for c in (
            "tach_verdict", "rate_meas_rad_s", "rate_est_rad_s", "request_nm", "viscous_nm", "coulomb_nm", "offset_nm",
            "dither_fsw_nm", "in_window", "comp_sign", "dither_enabled", "dither_amp_nm", "dither_freq_rad_s",
            "dither_t0_s", "cmd_torque_nm", "enable")]
    return cols


@dataclass(frozen=True)
class FlightTables:
    controller: ControllerParams
    compensation: CompensationParams
    tach: TachFormat
    vehicle: VehicleParams | None     # None: no attitude control (bench torque-profile runs)
    wheel_inertia_kg_m2: float

    @staticmethod
    def from_config(cfg, attitude: bool = True) -> "FlightTables":
        return FlightTables(cfg.controller, cfg.compensation, cfg.tach_format(),
                            cfg.vehicle if attitude else None, cfg.wheel.inertia_kg_m2)


class FlightSoftware:
    """The flight application for ``n_wheels`` wheels. Deterministic given its inputs."""

    def __init__(self, tables: FlightTables, n_wheels: int = 3, mode: Mode = Mode.CONTROL) -> None:
        self.t = tables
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
        self.cycle = 0
        self.tach_rejects = 0
        self.clamps = 0
        self.events = ev.EventLog()
        self.columns = record_columns(n_wheels)
        self._template = dict.fromkeys(self.columns)   # None: a column left unset fails the log encoder
        self._tach_bias = 0.5 * tables.tach.lsb_rad_s if tables.tach.quantization == "truncate" else 0.0
        # the per-wheel record names as tuples, unpacked once per wheel and cycle (cheaper than 22 dict lookups)
        self._in_keys = [tuple(f"{c}_{i}" for c in _IN_FIELDS) for i in range(n_wheels)]
        self._out_keys = [tuple(f"{c}_{i}" for c in _OUT_FIELDS) for i in range(n_wheels)]

    def set_mode(self, t_s: float, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self.events.emit(t_s, ev.MODE_CHANGE, old=self.mode.name, new=mode.name, why=why)
            self.mode = mode

    def step(self, t_s: float, tachs: list[TachSample | None], att: AttitudeSample | None = None,
             torque: TorqueSample | None = None, request_nm: list[float] | None = None,
             drive_faults: list[str | None] | None = None, slips: int = 0, lag_s: float = 0.0
             ) -> tuple[list[WheelCommand], dict]:
        """One cycle at ``t_s``. ``request_nm`` (bench profiles) replaces the attitude controller.

        ``drive_faults``: a backend's supervision verdict per wheel; any fault -> SAFE (latched).
        """
        tb = self.t
        c = tb.controller
        n = self.n
        emit = self.events.emit
        rec: dict = self._template.copy()          # every column, in column order (values set below)
        rec["cycle"] = self.cycle
        rec["t_s"] = t_s
        rec["slips"] = slips
        rec["lag_s"] = float(lag_s)
        # --- supervision -> mode (latched SAFE)
        if drive_faults:
            for i, f in enumerate(drive_faults):
                if f and self.mode != Mode.SAFE:
                    emit(t_s, ev.DRIVE_FAULT, wheel=i, fault=f)
                    self.set_mode(t_s, Mode.SAFE, f"wheel {i}: {f}")
        # --- tach validation and decoding
        rates = [0.0] * n
        valid = [False] * n
        signs = [0] * n
        fmt, timeout_s = tb.tach, c.tach_timeout_s
        ntach = len(tachs)
        for i in range(n):
            s = tachs[i] if i < ntach else None
            self.val_state[i], verdict, rate = validate_tach(self.val_state[i], s, t_s, timeout_s, fmt)
            ok = verdict is _V_OK
            valid[i] = ok
            rates[i] = rate
            if not ok:
                self.tach_rejects += 1
                emit(t_s, ev.TACH_REJECTED, wheel=i, reason=verdict.name)
            else:
                signs[i] = s.sign
                if self.last_verdict[i] is not _V_OK:
                    emit(t_s, ev.TACH_RECOVERED, wheel=i)
            self.last_verdict[i] = verdict
            # the record's per-wheel input fields (_IN_FIELDS); plain stores are the cheapest form
            k_t, k_counts, k_sign, k_seq, k_status, k_verdict, k_fault, k_rate = self._in_keys[i]
            if s is not None:
                rec[k_t], rec[k_counts], rec[k_sign], rec[k_seq] = s.t_s, s.counts, s.sign, s.seq
                rec[k_status] = 0 if s.status is _S_OK else int(s.status)
            else:
                rec[k_t], rec[k_counts], rec[k_sign], rec[k_seq], rec[k_status] = _NO_TACH
            rec[k_verdict] = 0 if ok else int(verdict)
            rec[k_fault] = 1 if (drive_faults and i < len(drive_faults) and drive_faults[i]) else 0
            rec[k_rate] = rate
        # --- attitude control
        att_ok = False
        err = (0.0, 0.0, 0.0)
        if att is not None:
            q, w = att.q_bl, att.rate_rad_s
            rec["att_t_s"] = att.t_s
            rec["att_seq"] = att.seq
            rec["att_status"] = int(att.status)
            rec["q_x"], rec["q_y"], rec["q_z"], rec["q_w"] = q[0], q[1], q[2], q[3]
            rec["rate_x_rad_s"], rec["rate_y_rad_s"], rec["rate_z_rad_s"] = w[0], w[1], w[2]
            att_ok = (att.status == SampleStatus.OK and t_s - att.t_s <= timeout_s
                      and att.seq != self.last_att_seq
                      and math.isfinite(q[0] + q[1] + q[2] + q[3] + w[0] + w[1] + w[2]))
            if not att_ok:
                emit(t_s, ev.ATT_REJECTED, reason="status/age/seq/finite")
            self.last_att_seq = att.seq
        else:
            rec.update(_NO_ATTITUDE)
        if request_nm is not None:
            requests = [float(request_nm[i]) for i in range(n)]
        elif att_ok and tb.vehicle is not None:
            jw = tb.wheel_inertia_kg_m2
            h = (jw * rates[0], jw * rates[1], jw * rates[2]) if n == 3 else \
                tuple([jw * rates[i] for i in range(n)] + [0.0] * (3 - n))
            self.att_state, tau, err = attitude_step(
                self.att_state, att.q_bl, att.rate_rad_s, h, self.period_s, self.gains,
                tb.vehicle.inertia_kg_m2, tb.vehicle.orbit_rate_rad_s, c.gyroscopic_ff, c.torque_limit_nm)
            requests = list(allocate(tau)) if n == 3 else list(allocate(tau))[:n]
        else:
            requests = [0.0] * n
        rec["att_err_x_rad"], rec["att_err_y_rad"], rec["att_err_z_rad"] = err
        # --- compensation, limiter, failsafe
        cmds: list[WheelCommand] = []
        gate_mode = self.mode == Mode.CONTROL
        comp, wheels_on, bias, limit = tb.compensation, tb.compensation.wheels, self._tach_bias, c.torque_limit_nm
        cycle = self.cycle
        for i in range(n):
            st = self.comp_state[i]
            was_in = st.in_window
            st, co = compensation_step(st, comp, wheels_on[i] if i < 3 else True, rates[i], signs[i],
                                       requests[i], t_s, bias)
            self.comp_state[i] = st
            (visc, coul, off, dfsw, in_win, sgn, d_req, d_amp, d_freq, d_t0, est) = co
            if in_win != was_in:
                if in_win:
                    emit(t_s, ev.WINDOW_ENTER, wheel=i, sign=sgn)
                else:
                    emit(t_s, ev.WINDOW_EXIT, wheel=i)
            gate = gate_mode and valid[i]
            req = requests[i]
            tq, amp, clamped = limit_torque(req + (visc + coul + off + dfsw), d_amp, limit, gate)
            if clamped:
                self.clamps += 1
                emit(t_s, ev.CMD_CLAMPED, wheel=i, limit=limit)
            if gate and d_req and amp > 0.0:
                cmds.append(WheelCommand(t_s, tq, cycle, gate, True, amp, d_freq, d_t0))
                d_on = 1
            else:
                cmds.append(WheelCommand(t_s, tq, cycle, gate, False, 0.0, 0.0, 0.0))
                d_on, amp, d_freq, d_t0 = 0, 0.0, 0.0, 0.0
            # the record's per-wheel output fields (_OUT_FIELDS)
            (k_req, k_est, k_visc, k_coul, k_off, k_dfsw, k_win, k_sgn, k_den, k_damp, k_dfreq, k_dt0, k_cmd,
             k_en) = self._out_keys[i]
            rec[k_req], rec[k_est], rec[k_visc], rec[k_coul], rec[k_off], rec[k_dfsw] = req, est, visc, coul, off, dfsw
            rec[k_win], rec[k_sgn], rec[k_den] = (1 if in_win else 0), sgn, d_on
            rec[k_damp], rec[k_dfreq], rec[k_dt0], rec[k_cmd], rec[k_en] = amp, d_freq, d_t0, tq, (1 if gate else 0)
        if torque is not None:
            rec["torque_sensor_t_s"] = torque.t_s
            rec["torque_sensor_seq"] = torque.seq
            rec["torque_sensor_nm"] = torque.torque_nm
            rec["torque_sensor_status"] = int(torque.status)
        else:
            rec.update(_NO_TORQUE)
        rec["mode"] = int(self.mode)
        rec["tach_rejects"] = self.tach_rejects
        rec["clamps"] = self.clamps
        rec["events"] = self.events.total
        self.cycle += 1
        return cmds, rec
