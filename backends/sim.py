"""The simulation behind the one loop: N simulated vehicles (``sim.spacecraft.SimSpacecraft``) in
lockstep on a ``SimClock``, the truth kept per control period for metrics and figures."""
from __future__ import annotations

import numpy as np
from rwdither.fsw.clock import SimClock
from rwdither.fsw.config import Config
from rwdither.fsw.interfaces import CycleInputs, CycleOutputs
from rwdither.sim import kernels as K
from rwdither.sim.spacecraft import SimSpacecraft
from rwdither.sim.truth import Recorder


class SimulationBackend:
    """N simulated vehicles behind ``fsw.loop.FlightLoop`` (lockstep; REQ SIM-LOOP-001).

    ``sample`` reads a vehicle's three tachs and its attitude sensor at the tick, ``apply`` writes its
    three commands, ``advance`` integrates the batch over one period. With ``keep_truth`` the plant
    state at each tick, the interval statistics and the commands are streamed into arrays sized for
    the scenario (``n_cycles`` ticks, allocated once; a run past it grows them by half again) for
    ``recorder()``: 30 floats per vehicle and tick, no Python object per tick, so memory does not grow
    while the scenario runs. Without ``keep_truth`` nothing is kept (a warm start, a soak).
    """

    def __init__(self, configs: Config | list[Config], keep_truth: bool = True) -> None:
        cl = configs if isinstance(configs, list) else [configs]
        c0 = cl[0]
        for c in cl:
            if (c.controller.rate_hz, c.scenario.duration_s, c.scenario.t0_s) != \
                    (c0.controller.rate_hz, c0.scenario.duration_s, c0.scenario.t0_s):
                raise ValueError("a batch must share controller.rate_hz and scenario duration/t0")
        self.configs = cl
        self.n = len(cl)
        self.sc = SimSpacecraft(cl)
        self.clock = SimClock(c0.scenario.t0_s)
        self.t0_s = c0.scenario.t0_s
        self.rate_hz = c0.controller.rate_hz
        self.n_cycles = int(round(c0.scenario.duration_s * c0.controller.rate_hz))
        self.done = False
        self.keep_truth = keep_truth
        self._k = 0                          # ticks whose truth is complete (sampled, commanded, advanced)
        cap = max(self.n_cycles, 1) if keep_truth else 0
        self._t = np.empty(cap)                              # tick times
        self._x = np.empty((cap, self.n, 15))                # plant state at each tick
        self._st = np.empty((cap, self.n, 12))               # interval statistics of each period
        self._cmd = np.zeros((cap, self.n, 3))               # flight-code torque commands per period

    def _grow(self) -> None:
        cap = max(4, len(self._t) * 3 // 2)
        for name in ("_t", "_x", "_st", "_cmd"):
            a = getattr(self, name)
            b = np.zeros((cap,) + a.shape[1:])
            b[:len(a)] = a
            setattr(self, name, b)

    def sample(self, i: int, t_s: float) -> CycleInputs:
        sc = self.sc
        if i == 0 and self.keep_truth:
            k = self._k
            if k >= len(self._t):
                self._grow()
            self._t[k] = t_s
            self._x[k] = sc.plant.x
        return CycleInputs(t_s, sc.read_tachs(i), sc.read_attitude(i), None, None, None)

    def apply(self, i: int, out: CycleOutputs) -> None:
        cmds = out.commands
        self.sc.write_commands(i, cmds)
        if self.keep_truth:
            self._cmd[self._k, i] = (cmds[0].torque_nm, cmds[1].torque_nm, cmds[2].torque_nm)

    def advance(self, t_s: float, period_s: float) -> None:
        st = self.sc.advance(period_s)
        if self.keep_truth:
            self._st[self._k] = st
            self._k += 1
        self.clock.advance(period_s)

    def recorder(self) -> Recorder:
        """The truth so far as a ``Recorder`` (for metrics and figures; its data are arrays)."""
        rec = Recorder()
        k = self._k
        if not k:
            return rec
        x = self._x[:k]                              # (K, n, 15)
        st = self._st[:k]                            # (K, n, 12)
        sgn = np.where(x[:, :, K.QW] >= 0.0, 1.0, -1.0)
        rec.t = self._t[:k].tolist()
        rec.data = {"att": 2.0 * sgn[:, :, None] * x[:, :, K.QX:K.QZ + 1], "attmax": st[:, :, 3:6],
                    "brate": x[:, :, K.WX:K.WZ + 1], "wrate": x[:, :, K.RW0:K.RW2 + 1], "wmean": st[:, :, 0:3],
                    "trm": st[:, :, 6:9], "modal": x[:, :, K.ETA],
                    "cmd": self._cmd[:k].copy()}
        return rec
