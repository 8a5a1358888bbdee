"""Torque-sensor calibration at the bench: the tare and the sign and scale check
(``analysis.calibration``) run as bench phases before an experiment.

- ``TaredSensor`` subtracts the tare from every later reading of any sensor object with
  ``read_torque()``, so the flight code, the high-rate log and the HIL coupling all see the tared
  torque, and records the sensor's own samples for the check.
- ``calibrate`` runs the tare at rest and the spin-up and back over the rig's one loop.

A failed tare or check raises ``analysis.calibration.CalibrationError`` (exit status 2).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from rwdither.analysis.calibration import (
    DEFAULT_SCALE_KEY,
    TARE_S,
    CalibrationError,
    check_gain,
    measure_tare,
    torque_balance_gain,
)
from rwdither.fsw.interfaces import SampleStatus, TorqueSample, WheelCommand

#: the calibration spin-up: this fraction of the controller's torque limit up to this rate (rad/s),
#: for at most this long (s), then the opposite torque back to zero rate
CHECK_TORQUE_FRACTION = 0.2
CHECK_RATE_RAD_S = 5.0
CHECK_TIMEOUT_S = 10.0


class TaredSensor:
    """Any torque sensor (``read_torque()``) with a tare subtracted from its OK readings.

    While ``recording`` it keeps every distinct sample it serves (by sequence number) as
    ``(t_s, raw torque_nm)``, NaN for a sample whose status is not OK (overrange, sensor fault):
    the calibration's series, on the sensor's own time stamps. Every other attribute (``start``,
    ``stop``, ``poll``, ``fault``, ``last_sample``, counters ...) is the sensor's own.
    """

    def __init__(self, sensor: Any) -> None:
        self.sensor = sensor
        self.offset_nm = 0.0
        self.recording = False
        self.samples: list[tuple[float, float]] = []
        self._last_seq: int | None = None

    def read_torque(self) -> TorqueSample | None:
        s = self.sensor.read_torque()
        if s is None:
            return s
        ok = s.status == SampleStatus.OK
        if self.recording and s.seq != self._last_seq:
            self.samples.append((float(s.t_s), float(s.torque_nm) if ok else math.nan))
        self._last_seq = s.seq
        if not ok or not self.offset_nm:
            return s
        return s._replace(torque_nm=s.torque_nm - self.offset_nm)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.sensor, name)


def calibrate(rig: Any, flight: Any, progress: Any = None,
              log_files_for: Callable[[int, str], tuple[str, str]] | None = None) -> dict[str, Any] | None:
    """The bench's calibration before an experiment: the tare at rest, then the sign and scale
    check over a torque step: ``CHECK_TORQUE_FRACTION`` of the controller's torque limit until the
    wheel reaches ``CHECK_RATE_RAD_S`` (at most ``CHECK_TIMEOUT_S``), the opposite torque until it
    is back at zero rate, then zero torque.

    Its three phases (``calibration tare``, ``calibration spin-up``, ``calibration stop``) are
    bench phases of their own, outside the experiment's (``rig.loops`` is the experiment's
    alone; they are ``rig.calibration_loops``), logged at ``log_files_for(n, phase)`` (None: no
    logs). The tare is applied from then
    on (``rig.sensor`` becomes a ``TaredSensor``) and kept as ``rig.calibration`` (the meta of
    every later log records it). Returns ``{"tare", "sensor_gain", "phases"}`` (each phase with
    its logs), ``{"backend_fault", ...}`` when the backend faulted meanwhile (the experiment
    then finds the fault and reports it), or None without a sensor. Raises
    ``CalibrationError`` for a sensor that fails the tare or the check.
    """
    from rwdither.harness import bench as hb
    if rig.sensor is None:
        return None
    sensor = rig.sensor if isinstance(rig.sensor, TaredSensor) else TaredSensor(rig.sensor)
    rig.sensor = sensor
    cfg = hb._phase_config(flight, comp=hb.OFF)
    torque = CHECK_TORQUE_FRACTION * flight.controller.torque_limit_nm
    saved = rig.loops, rig.log_files_for
    rig.loops, rig.log_files_for = [], log_files_for
    try:
        def phase(name: str) -> Any:
            return hb.BenchPhase(rig, cfg, progress=progress, end_on_fault=True, phase=f"calibration {name}")
        tare_loop = phase("tare")
        sensor.offset_nm, sensor.samples, sensor.recording = 0.0, [], True
        try:
            tare_loop.run(TARE_S, lambda t, w: 0.0)
        finally:
            sensor.recording = False
        fault = hb.ended_by(rig, tare_loop)
        if fault is not None:
            return {"backend_fault": fault, "phases": _phases(rig.loops)}
        tare = measure_tare(sensor.samples, [h["rate_rad_s"] for h in tare_loop.hr])
        sensor.offset_nm = tare.offset_nm
        sensor.samples, sensor.recording = [], True
        done = False
        try:
            spin = phase("spin-up")
            spin.run(CHECK_TIMEOUT_S, lambda t, w: torque, stop_when=lambda t, w: w >= CHECK_RATE_RAD_S)
            stop = phase("stop")
            stop.run(CHECK_TIMEOUT_S, lambda t, w: -torque, stop_when=lambda t, w: w <= 0.0)
            # zero torque, the drive left enabled for the experiment (as between its own phases)
            rig.backend.write_command(WheelCommand(stop.t(), 0.0, stop.fsw.cycle, enable=True))
            done = True
        finally:
            sensor.recording = False
            if not done:
                rig.loops[-1].zero()
        fault = hb.ended_by(rig, spin, stop)
        if fault is not None:
            return {"backend_fault": fault, "tare": tare.to_json(), "phases": _phases(rig.loops)}
        # the sensor's own samples (tared; NaN = not OK), the rate interpolated to their time stamps
        hr = spin.hr + stop.hr
        ts = np.array([s[0] for s in sensor.samples], dtype=float)
        tq = np.array([s[1] for s in sensor.samples], dtype=float) - tare.offset_nm
        th = np.array([h["t_s"] for h in hr], dtype=float)
        if th.size < 2:
            raise CalibrationError("torque sensor check: the calibration spin-up recorded no samples")
        inside = (ts >= th[0]) & (ts <= th[-1])
        w = np.interp(ts, th, [h["rate_rad_s"] for h in hr])
        J = flight.wheel.inertia_kg_m2
        g = torque_balance_gain(ts, w, tq, J, inside)
        where = f"a spin-up to {CHECK_RATE_RAD_S:g} rad/s and back at {torque:g} N-m"
        if g is None:
            raise CalibrationError(f"torque sensor check: {where} gave no usable torque balance (the "
                                   f"wheel's rate or the sensor's torque too small to tell a gain)")
        check_gain(g, where, J, getattr(sensor.sensor, "scale_key", DEFAULT_SCALE_KEY))
        out = {"tare": tare.to_json(), "sensor_gain": g.to_json(), "phases": _phases(rig.loops)}
        rig.calibration = out
        return out
    finally:
        for lp in rig.loops:
            lp.close_logs()
        rig.calibration_loops = rig.loops
        rig.loops, rig.log_files_for = saved


def _phases(loops: list) -> list[dict[str, Any]]:
    return [{"phase": lp.phase, "log": lp.log_paths[0] if lp.log_paths else None,
             "hr": lp.log_paths[1] if lp.log_paths else None} for lp in loops]
