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

from fsw import events as ev
from fsw.config import CompensationParams, ControllerParams, VehicleParams
from fsw.control.attitude import AttitudeGains, AttitudeState, allocate, attitude_step
from fsw.control.compensation import CompState, compensation_step
from fsw.control.limiter import limit_torque
from fsw.health.validator import ValidatorState, Verdict, validate_tach
from fsw.interfaces import AttitudeSample, Mode, SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

AXES = "xyz"


_WHEEL_FIELDS = ("tach_t_s", "tach_counts", "tach_sign", "tach_seq", "tach_status", "drive_fault", "tach_verdict",
                 "rate_meas_rad_s", "rate_est_rad_s",
                 "request_nm", "viscous_nm", "coulomb_nm", "offset_nm", "dither_fsw_nm", "in_window", "comp_sign",
                 "dither_enabled", "dither_amp_nm", "dither_freq_rad_s", "dither_t0_s", "cmd_torque_nm", "enable")


def record_columns(n_wheels: int) -> list[str]:
    """The telemetry record's columns (one record per cycle); also the replay format."""
    cols = ["cycle", "t_s", "mode", "slips",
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
        self._tach_bias = 0.5 * tables.tach.lsb_rad_s if tables.tach.quantization == "truncate" else 0.0
        self._keys = [{c: f"{c}_{i}" for c in _WHEEL_FIELDS} for i in range(n_wheels)]

    def set_mode(self, t_s: float, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self.events.emit(t_s, ev.MODE_CHANGE, old=self.mode.name, new=mode.name, why=why)
            self.mode = mode

    def step(self, t_s: float, tachs: list[TachSample | None], att: AttitudeSample | None = None,
             torque: TorqueSample | None = None, request_nm: list[float] | None = None,
             drive_faults: list[str | None] | None = None, slips: int = 0
             ) -> tuple[list[WheelCommand], dict]:
        """One cycle at ``t_s``. ``request_nm`` (bench profiles) replaces the attitude controller.

        ``drive_faults``: a backend's supervision verdict per wheel; any fault -> SAFE (latched).
        """
        tb = self.t
        c = tb.controller
        rec: dict = {"cycle": self.cycle, "t_s": t_s, "slips": slips}
        # --- supervision -> mode (latched SAFE)
        if drive_faults:
            for i, f in enumerate(drive_faults):
                if f and self.mode != Mode.SAFE:
                    self.events.emit(t_s, ev.DRIVE_FAULT, wheel=i, fault=f)
                    self.set_mode(t_s, Mode.SAFE, f"wheel {i}: {f}")
        # --- tach validation and decoding
        rates = [0.0] * self.n
        valid = [False] * self.n
        for i in range(self.n):
            s = tachs[i] if i < len(tachs) else None
            self.val_state[i], verdict, rate = validate_tach(self.val_state[i], s, t_s, c.tach_timeout_s, tb.tach)
            valid[i] = verdict == Verdict.OK
            rates[i] = rate
            if not valid[i]:
                self.tach_rejects += 1
                self.events.emit(t_s, ev.TACH_REJECTED, wheel=i, reason=verdict.name)
            elif self.last_verdict[i] != Verdict.OK:
                self.events.emit(t_s, ev.TACH_RECOVERED, wheel=i)
            self.last_verdict[i] = verdict
            kk = self._keys[i]
            rec[kk["tach_t_s"]] = s.t_s if s else -1.0
            rec[kk["tach_counts"]] = s.counts if s else -1
            rec[kk["tach_sign"]] = s.sign if s else 0
            rec[kk["tach_seq"]] = s.seq if s else -1
            rec[kk["tach_status"]] = int(s.status) if s else int(SampleStatus.TIMEOUT)
            rec[kk["tach_verdict"]] = int(verdict)
            rec[kk["drive_fault"]] = 1 if (drive_faults and i < len(drive_faults) and drive_faults[i]) else 0
            rec[kk["rate_meas_rad_s"]] = rate
        # --- attitude control
        att_ok = False
        err = (0.0, 0.0, 0.0)
        if att is not None:
            rec.update({"att_t_s": att.t_s, "att_seq": att.seq, "att_status": int(att.status),
                        "q_x": att.q_bl[0], "q_y": att.q_bl[1], "q_z": att.q_bl[2], "q_w": att.q_bl[3],
                        "rate_x_rad_s": att.rate_rad_s[0], "rate_y_rad_s": att.rate_rad_s[1],
                        "rate_z_rad_s": att.rate_rad_s[2]})
            att_ok = (att.status == SampleStatus.OK and t_s - att.t_s <= c.tach_timeout_s
                      and att.seq != self.last_att_seq
                      and math.isfinite(sum(att.q_bl) + sum(att.rate_rad_s)))
            if not att_ok:
                self.events.emit(t_s, ev.ATT_REJECTED, reason="status/age/seq/finite")
            self.last_att_seq = att.seq
        else:
            rec.update({"att_t_s": -1.0, "att_seq": -1, "att_status": int(SampleStatus.TIMEOUT),
                        "q_x": 0.0, "q_y": 0.0, "q_z": 0.0, "q_w": 1.0,
                        "rate_x_rad_s": 0.0, "rate_y_rad_s": 0.0, "rate_z_rad_s": 0.0})
        if request_nm is not None:
            requests = [float(request_nm[i]) for i in range(self.n)]
        elif att_ok and tb.vehicle is not None:
            h = [tb.wheel_inertia_kg_m2 * rates[i] for i in range(self.n)] + [0.0] * (3 - self.n)
            self.att_state, tau, err = attitude_step(
                self.att_state, att.q_bl, att.rate_rad_s, (h[0], h[1], h[2]), self.period_s, self.gains,
                tb.vehicle.inertia_kg_m2, tb.vehicle.orbit_rate_rad_s, c.gyroscopic_ff, c.torque_limit_nm)
            requests = list(allocate(tau))[: self.n]
        else:
            requests = [0.0] * self.n
        rec.update({"att_err_x_rad": err[0], "att_err_y_rad": err[1], "att_err_z_rad": err[2]})
        # --- compensation, limiter, failsafe
        cmds: list[WheelCommand] = []
        gate_mode = self.mode == Mode.CONTROL
        for i in range(self.n):
            was_in = self.comp_state[i].in_window
            self.comp_state[i], co = compensation_step(
                self.comp_state[i], tb.compensation, tb.compensation.wheels[i] if i < 3 else True,
                rates[i], tachs[i].sign if (valid[i] and tachs[i] is not None) else 0, requests[i], t_s,
                self._tach_bias)
            if co.in_window != was_in:
                if co.in_window:
                    self.events.emit(t_s, ev.WINDOW_ENTER, wheel=i, sign=co.sign)
                else:
                    self.events.emit(t_s, ev.WINDOW_EXIT, wheel=i)
            gate = gate_mode and valid[i]
            total = requests[i] + co.total_fsw_nm
            tq, amp, clamped = limit_torque(total, co.dither_amplitude_nm, c.torque_limit_nm, gate)
            if clamped:
                self.clamps += 1
                self.events.emit(t_s, ev.CMD_CLAMPED, wheel=i, limit=c.torque_limit_nm)
            d_on = gate and co.dither_enabled and amp > 0.0
            cmd = WheelCommand(t_s=t_s, torque_nm=tq, seq=self.cycle, enable=gate,
                               dither_enabled=d_on, dither_amplitude_nm=amp if d_on else 0.0,
                               dither_freq_rad_s=co.dither_freq_rad_s if d_on else 0.0,
                               dither_t0_s=co.dither_t0_s if d_on else 0.0)
            cmds.append(cmd)
            kk = self._keys[i]
            rec[kk["request_nm"]] = requests[i]
            rec[kk["rate_est_rad_s"]] = co.rate_est_rad_s
            rec[kk["viscous_nm"]] = co.viscous_nm
            rec[kk["coulomb_nm"]] = co.coulomb_nm
            rec[kk["offset_nm"]] = co.offset_nm
            rec[kk["dither_fsw_nm"]] = co.dither_fsw_nm
            rec[kk["in_window"]] = int(co.in_window)
            rec[kk["comp_sign"]] = co.sign
            rec[kk["dither_enabled"]] = int(cmd.dither_enabled)
            rec[kk["dither_amp_nm"]] = cmd.dither_amplitude_nm
            rec[kk["dither_freq_rad_s"]] = cmd.dither_freq_rad_s
            rec[kk["dither_t0_s"]] = cmd.dither_t0_s
            rec[kk["cmd_torque_nm"]] = cmd.torque_nm
            rec[kk["enable"]] = int(cmd.enable)
        if torque is not None:
            rec.update({"torque_sensor_t_s": torque.t_s, "torque_sensor_seq": torque.seq,
                        "torque_sensor_nm": torque.torque_nm, "torque_sensor_status": int(torque.status)})
        else:
            rec.update({"torque_sensor_t_s": -1.0, "torque_sensor_seq": -1, "torque_sensor_nm": 0.0,
                        "torque_sensor_status": int(SampleStatus.TIMEOUT)})
        rec.update({"mode": int(self.mode), "tach_rejects": self.tach_rejects, "clamps": self.clamps,
                    "events": sum(self.events.counts.values())})
        self.cycle += 1
        return cmds, rec
