"""The simulated spacecraft behind the flight code's HAL: plant, wheel drive electronics, sensors.

``SimSpacecraft`` holds N independent vehicles (a batch) and offers, per vehicle, the devices the
flight code sees: three ``SimTach`` (12-bit magnitude + sign, sampled at the control instants), an
``SimAttitudeSensor`` (attitude relative to LVLH + gyro rates, optional seeded noise and
quantization) and three ``SimWheelDrive`` (torque setpoint held between commands, motor limit,
and the optional continuous "analog" dither generator of the drive electronics, which the plant
kernel evaluates at every integration stage).
"""
from __future__ import annotations

import numpy as np

from fsw.config import Config
from fsw.interfaces import AttitudeSample, SampleStatus, TachSample, WheelCommand
from sim import kernels as K
from sim.vehicle import VehiclePlant, small_angle_quaternion


class SimSpacecraft:
    def __init__(self, configs: Config | list[Config], n: int | None = None) -> None:
        cl = configs if isinstance(configs, list) else [configs] * (n or 1)
        self.configs = cl
        self.n = len(cl)
        self.plant = VehiclePlant(cl)
        self.fmt = [c.tach_format() for c in cl]
        self.rng = [np.random.default_rng(c.sensors.seed + i) for i, c in enumerate(cl)]
        self.delay = [c.controller.command_delay == "one_cycle" for c in cl]
        z = np.zeros((self.n, 3))
        self.cmd = z.copy()
        self.damp = z.copy()
        self.dfreq = z.copy()
        self.dt0 = z.copy()
        self._pending: list[list[WheelCommand | None]] = [[None] * 3 for _ in range(self.n)]
        self.seq = 0

    @property
    def t_s(self) -> float:
        return self.plant.t_s

    # --- sensors ----------------------------------------------------------------------------
    def read_tach(self, i: int, j: int) -> TachSample:
        w = float(self.plant.x[i, K.RW0 + j])
        sd = self.configs[i].sensors.tach_noise_rad_s
        if sd > 0.0:
            w += float(self.rng[i].normal(0.0, sd))
        counts, sign = self.fmt[i].encode(w)
        return TachSample(self.t_s, counts, sign, self.seq)

    def read_attitude(self, i: int) -> AttitudeSample:
        s = self.configs[i].sensors
        q = self.plant.q_bl[i].copy()
        w = self.plant.body_rate_rad_s[i].copy()
        if s.attitude_noise_rad > 0 or s.attitude_quantum_rad > 0:
            err = 2.0 * q[:3] * (1.0 if q[3] >= 0 else -1.0)
            if s.attitude_noise_rad > 0:
                err = err + self.rng[i].normal(0.0, s.attitude_noise_rad, 3)
            if s.attitude_quantum_rad > 0:
                err = np.round(err / s.attitude_quantum_rad) * s.attitude_quantum_rad
            q = small_angle_quaternion(err)
        if s.rate_noise_rad_s > 0:
            w = w + self.rng[i].normal(0.0, s.rate_noise_rad_s, 3)
        return AttitudeSample(self.t_s, (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                              (float(w[0]), float(w[1]), float(w[2])), self.seq, SampleStatus.OK)

    # --- actuators --------------------------------------------------------------------------
    def write_command(self, i: int, j: int, cmd: WheelCommand) -> None:
        if self.delay[i]:
            cmd, self._pending[i][j] = self._pending[i][j], cmd
            if cmd is None:
                return
        self._apply(i, j, cmd)

    def _apply(self, i: int, j: int, cmd: WheelCommand) -> None:
        on = cmd.enable
        self.cmd[i, j] = cmd.torque_nm if on else 0.0
        d = on and cmd.dither_enabled
        self.damp[i, j] = cmd.dither_amplitude_nm if d else 0.0
        self.dfreq[i, j] = cmd.dither_freq_rad_s if d else 0.0
        self.dt0[i, j] = cmd.dither_t0_s if d else 0.0

    # --- time -------------------------------------------------------------------------------
    def advance(self, duration_s: float) -> np.ndarray:
        """Integrate the plant over one control period with the held commands; -> interval stats."""
        st = self.plant.advance(duration_s, self.cmd, self.damp, self.dfreq, self.dt0)
        self.seq += 1
        return st


class SimTach:
    """HAL adapter: one wheel's tachometer of one simulated vehicle."""

    def __init__(self, sc: SimSpacecraft, i: int, j: int) -> None:
        self.sc, self.i, self.j = sc, i, j

    def read_tach(self) -> TachSample:
        return self.sc.read_tach(self.i, self.j)


class SimAttitudeSensor:
    def __init__(self, sc: SimSpacecraft, i: int) -> None:
        self.sc, self.i = sc, i

    def read_attitude(self) -> AttitudeSample:
        return self.sc.read_attitude(self.i)


class SimWheelDrive:
    """HAL adapter: one wheel drive; the electronics clamp again (plant motor limit)."""

    def __init__(self, sc: SimSpacecraft, i: int, j: int) -> None:
        self.sc, self.i, self.j = sc, i, j

    def write_command(self, cmd: WheelCommand) -> None:
        self.sc.write_command(self.i, self.j, cmd)
