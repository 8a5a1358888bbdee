"""The simulated spacecraft behind the flight code's HAL: plant, wheel drive electronics, sensors.

``backends.sim.SimulationBackend`` puts a ``SimSpacecraft`` behind the one control loop
(``fsw.loop``): N vehicles in lockstep on a ``SimClock``, the truth kept per control period.

``SimSpacecraft`` holds N independent vehicles (a batch) and offers, per vehicle, the devices the
flight code sees: three ``SimTach`` (12-bit magnitude + sign, sampled at the control instants), an
``SimAttitudeSensor`` (attitude relative to LVLH + gyro rates, optional seeded noise and
quantization) and three ``SimWheelDrive`` (torque setpoint held between commands, motor limit,
and the optional continuous "analog" dither generator of the drive electronics, which the plant
kernel evaluates at every integration stage).
"""
from __future__ import annotations

import math

import numpy as np
from rwdither.fsw.config import Config
from rwdither.fsw.interfaces import AttitudeSample, SampleStatus, TachSample, WheelCommand
from rwdither.sim import kernels as K
from rwdither.sim.vehicle import VehiclePlant, small_angle_q


class SimSpacecraft:
    def __init__(self, configs: Config | list[Config], n: int | None = None) -> None:
        cl = configs if isinstance(configs, list) else [configs] * (n or 1)
        self.configs = cl
        self.n = len(cl)
        self.plant = VehiclePlant(cl)
        self.fmt = [c.tach_format() for c in cl]
        self.rng = [np.random.default_rng(c.sensors.seed + i) for i, c in enumerate(cl)]
        self.delay = [c.controller.command_delay == "one_cycle" for c in cl]
        # the drive electronics' held inputs, one (N, 4, 3) array for the plant kernel; the four
        # names are views of its rows: setpoint, dither amplitude, frequency, phase reference time
        self.u = np.zeros((self.n, 4, 3))
        self.cmd, self.damp, self.dfreq, self.dt0 = (self.u[:, r, :] for r in range(4))
        self._pending: list[list[WheelCommand | None]] = [[None] * 3 for _ in range(self.n)]
        self.seq = 0
        self._nsteps: dict[float, tuple[int, float]] = {}
        self._tach_sd = [c.sensors.tach_noise_rad_s for c in cl]
        self._att_noisy = [c.sensors.attitude_noise_rad > 0 or c.sensors.attitude_quantum_rad > 0
                           or c.sensors.rate_noise_rad_s > 0 for c in cl]

    @property
    def t_s(self) -> float:
        return self.plant.t_s

    # --- sensors ----------------------------------------------------------------------------
    def read_tach(self, i: int, j: int) -> TachSample:
        w = self.plant.x[i, K.RW0 + j].item()
        sd = self._tach_sd[i]
        if sd > 0.0:
            w += float(self.rng[i].normal(0.0, sd))
        counts, sign = self.fmt[i].encode(w)
        return TachSample(self.plant.t_s, counts, sign, self.seq)

    def read_tachs(self, i: int) -> list[TachSample]:
        """The three tach samples of vehicle ``i`` (the same as three ``read_tach`` calls, in one pass)."""
        if self._tach_sd[i] > 0.0:
            return [self.read_tach(i, 0), self.read_tach(i, 1), self.read_tach(i, 2)]
        w0, w1, w2 = self.plant.x[i, K.RW0:K.RW2 + 1].tolist()
        enc, t, seq = self.fmt[i].encode, self.plant.t_s, self.seq
        c0, s0 = enc(w0)
        c1, s1 = enc(w1)
        c2, s2 = enc(w2)
        return [TachSample(t, c0, s0, seq), TachSample(t, c1, s1, seq), TachSample(t, c2, s2, seq)]

    def read_attitude(self, i: int) -> AttitudeSample:
        s = self.configs[i].sensors
        if not self._att_noisy[i]:
            xi = self.plant.x[i]
            return AttitudeSample(self.plant.t_s, tuple(xi[K.QX:K.QW + 1].tolist()),
                                  tuple(xi[K.WX:K.WZ + 1].tolist()), self.seq, SampleStatus.OK)
        xi = self.plant.x[i]
        rng = self.rng[i]
        n_att = rng.normal(0.0, s.attitude_noise_rad, 3).tolist() if s.attitude_noise_rad > 0 else [0.0] * 3
        n_rate = rng.normal(0.0, s.rate_noise_rad_s, 3).tolist() if s.rate_noise_rad_s > 0 else [0.0] * 3
        qx, qy, qz, qw, wx, wy, wz = xi[K.QX:K.WZ + 1].tolist()
        q0, q1, q2, q3, w0, w1, w2 = measured_attitude(qx, qy, qz, qw, wx, wy, wz, s.attitude_noise_rad > 0,
                                                       s.attitude_quantum_rad, s.rate_noise_rad_s > 0, n_att[0],
                                                       n_att[1], n_att[2], n_rate[0], n_rate[1], n_rate[2])
        return AttitudeSample(self.t_s, (q0, q1, q2, q3), (w0, w1, w2), self.seq, SampleStatus.OK)

    # --- actuators --------------------------------------------------------------------------
    def write_command(self, i: int, j: int, cmd: WheelCommand) -> None:
        if self.delay[i]:
            cmd, self._pending[i][j] = self._pending[i][j], cmd
            if cmd is None:
                return
        self._apply(i, j, cmd)

    def write_commands(self, i: int, cmds: list[WheelCommand]) -> None:
        """Vehicle ``i``'s three wheel commands (the same as three ``write_command`` calls)."""
        if self.delay[i]:
            for j in range(3):
                self.write_command(i, j, cmds[j])
            return
        for j in range(3):
            self._apply(i, j, cmds[j])

    def _apply(self, i: int, j: int, cmd: WheelCommand) -> None:
        on = cmd.enable
        self.cmd[i, j] = cmd.torque_nm if on else 0.0
        d = on and cmd.dither_enabled
        self.damp[i, j] = cmd.dither_amplitude_nm if d else 0.0
        self.dfreq[i, j] = cmd.dither_freq_rad_s if d else 0.0
        self.dt0[i, j] = cmd.dither_t0_s if d else 0.0

    def make_momentum_proxy(self, i: int, j: int, rate_rad_s: float) -> None:
        """Wheel ``j`` of vehicle ``i`` becomes a frictionless momentum proxy at ``rate_rad_s`` (hardware
        in the loop: the bench wheel stands in for it, and only ``drive_momentum_proxy`` moves it)."""
        wp = self.plant.wp[i, j]
        wp[K.WP_MODEL] = K.COULOMB
        wp[K.WP_B2] = 0.0
        wp[K.WP_D] = 0.0
        wp[K.WP_TMAX] = 1e9
        self.plant.x[i, K.RW0 + j] = rate_rad_s

    def drive_momentum_proxy(self, i: int, j: int, torque_nm: float) -> None:
        """Hold motor torque ``torque_nm`` on proxy wheel ``j`` for the coming period (no dither): the
        vehicle then receives exactly the reaction ``-torque_nm`` measured on the bench."""
        self.cmd[i, j] = torque_nm
        self.damp[i, j] = 0.0

    # --- time -------------------------------------------------------------------------------
    def advance(self, duration_s: float) -> np.ndarray:
        """Integrate the plant over one control period with the held commands; -> interval stats."""
        nh = self._nsteps.get(duration_s)
        if nh is None:
            nh = self._nsteps[duration_s] = self.plant.steps_for(duration_s)
        st = self.plant.run_steps(nh[0], nh[1], self.u)
        self.seq += 1
        return st


def round_half_even(v: float) -> float:
    """``np.round(v)`` of one float (ties to even), in plain arithmetic."""
    f = math.floor(v)
    d = v - f
    if d > 0.5 or (d == 0.5 and f % 2.0 != 0.0):
        return f + 1.0
    return f


def measured_attitude(qx: float, qy: float, qz: float, qw: float, wx: float, wy: float, wz: float, att_noisy: bool,
                      quantum_rad: float, rate_noisy: bool, n0: float, n1: float, n2: float, r0: float, r1: float,
                      r2: float) -> tuple[float, float, float, float, float, float, float]:
    """The attitude sensor's reading of the true ``q_BL`` and body rate: the small-angle error with
    its noise ``n`` (drawn N(0, attitude_noise_rad)) and quantum, and the rate with its noise ``r``
    (the population kernel runs this same function on its pre-drawn normals)."""
    if att_noisy or quantum_rad > 0:
        sg = 1.0 if qw >= 0 else -1.0
        e0, e1, e2 = 2.0 * qx * sg, 2.0 * qy * sg, 2.0 * qz * sg
        if att_noisy:
            e0, e1, e2 = e0 + n0, e1 + n1, e2 + n2
        if quantum_rad > 0:
            e0 = round_half_even(e0 / quantum_rad) * quantum_rad
            e1 = round_half_even(e1 / quantum_rad) * quantum_rad
            e2 = round_half_even(e2 / quantum_rad) * quantum_rad
        qx, qy, qz, qw = small_angle_q(e0, e1, e2)
    if rate_noisy:
        wx, wy, wz = wx + r0, wy + r1, wz + r2
    return qx, qy, qz, qw, wx, wy, wz
